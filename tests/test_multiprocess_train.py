"""Multi-process training (issue 41): ``torchrun --standalone --nproc_per_node 2`` runs stock
``lerobot-train`` as two gloo ranks on the CPU for every policy type, SAFER-Nav on both backbones. The
ranks train on different samples and stay in sync, and the checkpoint rank 0 saves loads to rank 0's
tensors.

Each rank runs ``lerobot-train``'s own ``main`` through a recorder (``RECORDER``, written by the test):
it wraps the ``make_policy`` that ``lerobot_train`` calls, so that every rank saves the policy it
trained, the sample indices of its batches and its process group's backend; the library holds no
test hook."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from lerobot.policies.factory import get_policy_class
from safetensors.torch import load_file

from lerobot_safernav import schema

BIN = Path(sys.executable).parent
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "PYTHONWARNINGS": "ignore"}
STEPS, BATCH = 2, 2

pytestmark = pytest.mark.slow  # every test launches two lerobot-train processes

RECORDER = textwrap.dedent("""
    import json, os
    from pathlib import Path

    import torch
    import lerobot.scripts.lerobot_train as lerobot_train
    from lerobot_safernav.checkpoints.vint_checkpoint import save_state_dict_safetensors

    out = Path(os.environ["RANK_RECORD_DIR"]) / f"rank{os.environ['RANK']}"
    built = {}
    make_policy = lerobot_train.make_policy

    def recording_make_policy(*args, **kwargs):
        policy = make_policy(*args, **kwargs)
        built.update(policy=policy, initial=policy.state_dict(), indices=[])
        built["initial"] = {k: v.clone() for k, v in built["initial"].items()}
        forward = policy.forward

        def recording_forward(batch, *a, **k):
            built["indices"] += batch["index"].tolist()
            return forward(batch, *a, **k)

        policy.forward = recording_forward  # an instance attribute: what DDP's forward calls too
        built.update(backend=torch.distributed.get_backend(), world_size=torch.distributed.get_world_size())
        return policy

    lerobot_train.make_policy = recording_make_policy
    lerobot_train.main()
    policy = built["policy"]
    save_state_dict_safetensors(policy.state_dict(), f"{out}.safetensors")
    save_state_dict_safetensors(built["initial"], f"{out}_initial.safetensors")
    Path(f"{out}.json").write_text(json.dumps({
        "backend": built["backend"],
        "world_size": built["world_size"],
        "indices": built["indices"],
        "parameters": [name for name, _ in policy.named_parameters()],
        "trainable": [name for name, p in policy.named_parameters() if p.requires_grad],
    }))
""")

# (test id, policy type, flags): every type, SAFER-Nav on both backbones; conv4 encoders (the CPU's)
RUNS = [
    ("gnm", "gnm", ["--policy.image_encoder=conv4"]),
    ("vint", "vint", ["--policy.image_encoder=conv4"]),
    # NoMaD reads 96x96 by default; the shared dataset stores 64x85
    (
        "nomad",
        "nomad",
        ["--policy.image_encoder=conv4", "--policy.image_height=64", "--policy.image_width=85"],
    ),
    # the encoder, context and image size come from the backbone, fps and spacing from the dataset
    ("safernav-on-gnm", "safernav", ["--policy.backbone=gnm", "--policy.vint_checkpoint={gnm}"]),
    ("safernav-on-vint", "safernav", ["--policy.vint_checkpoint={vint}"]),
]


@pytest.fixture(scope="module")
def backbones(tmp_path_factory):
    """Random-init conv4 ``gnm`` and ``vint`` policy folders, the backbones SAFER-Nav starts from."""
    root = tmp_path_factory.mktemp("backbones")
    inputs, outputs = schema.policy_features(with_mask=False)
    for kind in ("gnm", "vint"):
        torch.manual_seed(0)
        policy_class = get_policy_class(kind)
        config = policy_class.config_class(
            device="cpu", input_features=inputs, output_features=outputs, image_encoder="conv4"
        )
        policy_class(config).save_pretrained(root / kind)
    return root


def two_rank_run(tmp_path, policy_type, dataset, flags):
    recorder = tmp_path / "recorder.py"
    recorder.write_text(RECORDER)
    out = tmp_path / "train"
    args = [
        str(BIN / "torchrun"),
        "--standalone",
        "--nproc_per_node=2",
        str(recorder),
        f"--policy.type={policy_type}",
        "--dataset.repo_id=local/safernav_test",
        f"--dataset.root={dataset}",
        f"--steps={STEPS}",
        f"--batch_size={BATCH}",
        "--num_workers=0",
        "--policy.device=cpu",
        "--policy.scheduler_warmup_steps=1",
        f"--output_dir={out}",
        "--save_freq=100000",
        *flags,
    ]
    env = {**ENV, "RANK_RECORD_DIR": str(tmp_path)}
    result = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, f"torchrun failed:\n{result.stdout[-3000:]}\n{result.stderr[-6000:]}"
    ranks = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in (0, 1)]
    states = [load_file(str(tmp_path / f"rank{r}.safetensors")) for r in (0, 1)]
    return out / "checkpoints" / "last" / "pretrained_model", ranks, states, tmp_path


@pytest.mark.parametrize("policy_type, flags", [r[1:] for r in RUNS], ids=[r[0] for r in RUNS])
def test_two_gloo_ranks_on_the_cpu_train_in_sync_and_save_rank_0s_tensors(
    tmp_path, sim_dataset, backbones, policy_type, flags
):
    flags = [f.format(gnm=backbones / "gnm", vint=backbones / "vint") for f in flags]
    checkpoint, ranks, states, records = two_rank_run(tmp_path, policy_type, sim_dataset, flags)
    assert [(r["backend"], r["world_size"]) for r in ranks] == [("gloo", 2), ("gloo", 2)]
    # each rank trained on its own samples: STEPS batches of BATCH windows, none shared
    first, second = (r["indices"] for r in ranks)
    assert len(first) == len(second) == STEPS * BATCH and not set(first) & set(second)

    # the checkpoint loads, and is rank 0's policy tensor for tensor
    loaded = get_policy_class(policy_type).from_pretrained(checkpoint).state_dict()
    assert loaded.keys() == states[0].keys()
    for key, tensor in states[0].items():
        assert torch.equal(loaded[key], tensor), key
    # DDP kept the ranks' weights equal though their batches differed
    for name in ranks[0]["parameters"]:
        assert torch.equal(states[0][name], states[1][name]), name
    # and they trained: a trainable weight moved from its start
    initial = load_file(str(records / "rank0_initial.safetensors"))
    assert any(not torch.equal(initial[name], states[0][name]) for name in ranks[0]["trainable"])

    config = json.loads((checkpoint / "config.json").read_text())
    assert (config["fps"], config["metric_waypoint_spacing"]) == (4.0, 0.05)  # the dataset's
    assert config["image_encoder"] == "conv4"
    if policy_type == "safernav":
        # SAFER-Nav's frozen backbone is the checkpoint's, tensor for tensor
        on_gnm = "--policy.backbone=gnm" in flags
        source = load_file(str(backbones / ("gnm" if on_gnm else "vint") / "model.safetensors"))
        frozen = [k for k in states[0] if k.startswith("model.backbone.")]
        # a gnm's network is its backbone (model.X), a vint's sits under model.backbone as SAFER-Nav's
        named = {k: "model." + k.removeprefix("model.backbone.") if on_gnm else k for k in frozen}
        assert frozen and all(torch.equal(states[0][k], source[named[k]]) for k in frozen)
