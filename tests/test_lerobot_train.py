"""The plugin as users run it: lerobot-train / accelerate launch with no discovery flag, checkpoints
reloaded in a fresh process, `vint` -> `safernav` fine-tuning, Hub upload and load by repo id."""

import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

BIN = Path(sys.executable).parent
ENV = {**os.environ, "HF_HUB_OFFLINE": "1", "PYTHONWARNINGS": "ignore"}
SPACING = "--policy.metric_waypoint_spacing=0.05"

pytestmark = pytest.mark.slow  # every test launches lerobot-train (or reuses a checkpoint it trained)


def run(args, cwd, timeout=2400, env=None):
    result = subprocess.run(args, cwd=cwd, env=env or ENV, capture_output=True, text=True, timeout=timeout)
    assert result.returncode == 0, (
        f"{args[0]} failed ({result.returncode}):\n{result.stdout[-3000:]}\n{result.stderr[-6000:]}"
    )
    return result.stdout + result.stderr


def train(tmp_path, name, policy_type, dataset, *extra, steps=2, batch=2, launcher=()):
    out = tmp_path / name
    if policy_type == "safernav" and not any(e.startswith("--policy.vint_checkpoint=") for e in extra):
        extra = (*extra, "--policy.allow_random_backbone=true")  # refused otherwise (see the test below)
    log = run(
        [
            *launcher,
            str(BIN / "lerobot-train"),
            f"--policy.type={policy_type}",
            "--dataset.repo_id=local/safernav_test",
            f"--dataset.root={dataset}",
            f"--steps={steps}",
            f"--batch_size={batch}",
            "--num_workers=0",
            "--policy.device=cpu",
            SPACING,
            f"--output_dir={out}",
            "--log_freq=1",
            "--save_freq=100000",
            *extra,
        ],
        cwd=tmp_path,
    )
    return out / "checkpoints" / "last" / "pretrained_model", log


@pytest.fixture(scope="module")
def vint_checkpoint(tmp_path_factory, sim_dataset):
    tmp = tmp_path_factory.mktemp("vint_run")
    checkpoint, log = train(tmp, "vint", "vint", sim_dataset, "--policy.scheduler_warmup_steps=1")
    return checkpoint, log


@pytest.fixture(scope="module")
def safernav_from_vint(tmp_path_factory, sim_dataset, vint_checkpoint):
    tmp = tmp_path_factory.mktemp("safernav_run")
    checkpoint, log = train(
        tmp,
        "safernav",
        "safernav",
        sim_dataset,
        f"--policy.vint_checkpoint={vint_checkpoint[0]}",
        "--policy.scheduler_warmup_steps=10",
        "--log_freq=20",
        steps=200,
        batch=2,
    )
    return checkpoint, log


def logged(log, key):
    return [float(v) for v in re.findall(rf" {key}:([0-9.]+)", log)]


def actions_of_two_fresh_processes(tmp_path, checkpoint, observation: str, steps: int, noise_seed=None):
    """Load ``checkpoint`` in two fresh processes and return the (steps, 1, D) actions each selects on
    the same ``observation`` (a Python expression drawing from the generator ``g``), with
    ``torch.manual_seed(noise_seed)`` first when given (a sampling policy's noise)."""
    seeding = "" if noise_seed is None else f"torch.manual_seed({noise_seed})"
    script = textwrap.dedent(f"""
        import sys, torch
        from lerobot_safernav.checkpoints.check_checkpoint import load_policy
        policy, pre, post = load_policy({str(checkpoint)!r})
        g = torch.Generator().manual_seed(0)
        {seeding}
        actions = []
        for step in range({steps}):
            obs = {observation}
            actions.append(post(policy.select_action(pre(obs))))
        torch.save(torch.stack(actions), sys.argv[1])
    """)
    (tmp_path / "load.py").write_text(script)
    first, second = tmp_path / "a.pt", tmp_path / "b.pt"
    run([sys.executable, str(tmp_path / "load.py"), str(first)], cwd=tmp_path)
    run([sys.executable, str(tmp_path / "load.py"), str(second)], cwd=tmp_path)
    return torch.load(first), torch.load(second)


def test_vint_trains_with_lerobot_train_and_no_discovery_flag(vint_checkpoint):
    checkpoint, log = vint_checkpoint
    config = json.loads((checkpoint / "config.json").read_text())
    assert config["type"] == "vint" and config["mha_num_attention_heads"] == 4
    assert len(logged(log, "loss")) == 2
    assert (checkpoint / "model.safetensors").is_file() and (
        checkpoint / "policy_preprocessor.json"
    ).is_file()


def test_a_video_dataset_trains_like_the_png_one(tmp_path, vint_checkpoint, sim_dataset_video):
    """Same episodes stored as lossless video (masks exact, RGB within 2/255): lerobot-train reads them
    as uint8 frames and the seeded run's losses match the PNG run's."""
    _, log = train(tmp_path, "vint_video", "vint", sim_dataset_video, "--policy.scheduler_warmup_steps=1")
    png_losses, video_losses = logged(vint_checkpoint[1], "loss"), logged(log, "loss")
    assert len(video_losses) == 2
    np.testing.assert_allclose(video_losses, png_losses, rtol=1e-2)


def test_nomad_trains_and_reloads_in_a_fresh_process_with_identical_samples(tmp_path, sim_dataset_96):
    """NoMaD through stock lerobot-train (its EMA updated by LeRobot's policy.update hook), then loaded
    by two fresh processes: with the same noise seed they sample the same trajectories."""
    checkpoint, log = train(tmp_path, "nomad", "nomad", sim_dataset_96, "--policy.scheduler_warmup_steps=1")
    assert len(logged(log, "loss_diffusion")) == 2 and len(logged(log, "goal_masked_fraction")) == 2
    weights = load_file(str(checkpoint / "model.safetensors"))
    assert int(weights["ema_updates"]) == 2
    # two updates copy the weights (NoMaD's EMA decay is 0 for them)
    key = "noise_pred_net.final_conv.1.weight"
    assert torch.equal(weights[f"ema.{key}"], weights[f"model.{key}"])
    observation = """{"observation.image": torch.rand(3, 96, 128, generator=g),
                   "observation.goal_image": torch.rand(3, 96, 128, generator=g)}"""
    a, b = actions_of_two_fresh_processes(tmp_path, checkpoint, observation, steps=2, noise_seed=7)
    assert a.shape == (2, 1, 20) and torch.equal(a, b)


def test_safernav_fine_tunes_from_vint_with_frozen_backbone_and_falling_loss(
    vint_checkpoint, safernav_from_vint
):
    checkpoint, log = safernav_from_vint
    source = load_file(str(vint_checkpoint[0] / "model.safetensors"))
    tuned = load_file(str(checkpoint / "model.safetensors"))
    backbone = [k for k in source if k.startswith("model.backbone.")]
    assert len(backbone) == 779  # the released ViNT's 799 tensors less sa_layer, _fc and the two heads
    # after 200 optimizer steps the backbone is still the source: no gradient, BatchNorm stats frozen
    assert all(torch.equal(source[k], tuned[k]) for k in backbone)
    assert any("running_mean" in k for k in backbone)
    # the segmentation encoder started as the observation encoder and was trained
    assert not torch.equal(
        tuned["model.seg_branch.encoder._conv_stem.weight"],
        source["model.backbone.obs_encoder._conv_stem.weight"],
    )
    config = json.loads((checkpoint / "config.json").read_text())
    assert config["vint_checkpoint"] is None and str(vint_checkpoint[0]) in config["initialized_from"]
    losses = logged(log, "loss")
    assert len(losses) == 10
    assert sum(losses[-3:]) / 3 < 0.8 * sum(losses[:3]) / 3, losses


def test_checkpoint_reloads_in_a_fresh_process_with_identical_actions(tmp_path, safernav_from_vint):
    checkpoint, _ = safernav_from_vint
    observation = """{"observation.image": torch.rand(3, 64, 85, generator=g),
                   "observation.mask": (torch.rand(3, 64, 85, generator=g) > 0.3).float(),
                   "observation.goal_image": torch.rand(3, 64, 85, generator=g)}"""
    a, b = actions_of_two_fresh_processes(tmp_path, checkpoint, observation, steps=3)
    assert a.shape == (3, 1, 20)
    assert torch.equal(a, b)


def weights_of(checkpoint):
    return load_file(str(checkpoint / "model.safetensors"))


def test_resumed_run_equals_an_uninterrupted_one(tmp_path, sim_dataset):
    """lerobot-train --resume loads the saved pipelines with its normalizer overrides, and continues
    exactly: stopped after step 2 and resumed to step 4 gives the weights of an uninterrupted run."""
    train(
        tmp_path,
        "full",
        "safernav",
        sim_dataset,
        "--save_freq=2",
        "--policy.scheduler_warmup_steps=1",
        "--policy.scheduler_decay_steps=40",  # the schedule lerobot-train does not know, resumed too
        steps=4,
    )
    full = tmp_path / "full" / "checkpoints"
    stopped = tmp_path / "stopped"
    shutil.copytree(tmp_path / "full", stopped, symlinks=True)
    shutil.rmtree(stopped / "checkpoints" / "000004")
    (stopped / "checkpoints" / "last").unlink()
    (stopped / "checkpoints" / "last").symlink_to("000002")
    log = run(
        [
            str(BIN / "lerobot-train"),
            f"--config_path={stopped / 'checkpoints/last/pretrained_model/train_config.json'}",
            "--resume=true",
            f"--output_dir={stopped}",
        ],
        cwd=tmp_path,
    )
    assert "Resuming data order" in log or "resum" in log.lower()
    saved = json.loads((full / "000002" / "pretrained_model" / "train_config.json").read_text())
    assert saved["scheduler"] == {
        "type": "cosine_annealing_over_horizon",
        "num_warmup_steps": 1,
        "num_decay_steps": 40,
    }
    resumed, uninterrupted = (
        weights_of(stopped / "checkpoints" / "000004" / "pretrained_model"),
        weights_of(full / "000004" / "pretrained_model"),
    )
    assert resumed.keys() == uninterrupted.keys()
    assert not torch.equal(
        weights_of(full / "000002" / "pretrained_model")["model.action_head.0.weight"],
        uninterrupted["model.action_head.0.weight"],
    )  # steps 3-4 did change the weights
    for key in uninterrupted:
        assert torch.allclose(resumed[key], uninterrupted[key], atol=1e-6), key


def test_fine_tuning_a_saved_checkpoint_starts_from_its_weights(tmp_path, vint_checkpoint):
    """--policy.path=<saved checkpoint>: lerobot-train loads the saved pipelines (overriding the
    normalizer) and the weights; with a zero learning rate one step leaves every parameter as saved."""
    source, _ = vint_checkpoint
    sim_dataset = json.loads((source / "train_config.json").read_text())["dataset"]["root"]
    out = tmp_path / "tuned"
    run(
        [
            str(BIN / "lerobot-train"),
            f"--policy.path={source}",
            "--dataset.repo_id=local/safernav_test",
            f"--dataset.root={sim_dataset}",
            "--steps=1",
            "--batch_size=2",
            "--num_workers=0",
            "--policy.device=cpu",
            "--policy.optimizer_lr=0",
            "--policy.optimizer_weight_decay=0",
            f"--output_dir={out}",
        ],
        cwd=tmp_path,
    )
    tuned, saved = weights_of(out / "checkpoints" / "last" / "pretrained_model"), weights_of(source)
    statistics = (
        "running_mean",
        "running_var",
        "num_batches_tracked",
    )  # BatchNorm updates them in train mode
    compared = [k for k in saved if not k.endswith(statistics)]
    assert len(compared) > 300
    for key in compared:
        assert torch.equal(tuned[key], saved[key]), key


def test_frozen_random_backbone_is_refused_with_the_flags_to_use(tmp_path, sim_dataset):
    result = subprocess.run(
        [
            str(BIN / "lerobot-train"),
            "--policy.type=safernav",
            "--dataset.repo_id=local/safernav_test",
            f"--dataset.root={sim_dataset}",
            "--steps=1",
            "--batch_size=2",
            "--num_workers=0",
            "--policy.device=cpu",
            SPACING,
            f"--output_dir={tmp_path / 'out'}",
        ],
        cwd=tmp_path,
        env=ENV,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode != 0
    assert "no ViNT weights were given" in result.stderr
    assert (
        "--policy.vint_checkpoint=" in result.stderr
        and "--policy.allow_random_backbone=true" in result.stderr
    )
    assert not (tmp_path / "out" / "checkpoints").exists()


def test_help_lists_config_fields_with_docstrings(tmp_path):
    out = run([str(BIN / "lerobot-train"), "--policy.type=safernav", "--help"], cwd=tmp_path, timeout=300)
    for field, words in [
        ("lambda_d", "L_dist"),
        ("blend_delta", "Hysteresis"),
        ("safe_band_thresholds", "not given in the paper"),
        ("vint_checkpoint", "released vint.pth"),
        ("scheduler_warmup_steps", "6,798"),
    ]:
        assert f"--policy.{field}" in out, field
        assert words in out, words


def test_accelerate_launch_discovers_the_plugin(tmp_path, sim_dataset):
    checkpoint, log = train(
        tmp_path,
        "acc",
        "safernav",
        sim_dataset,
        steps=1,
        launcher=(str(BIN / "accelerate"), "launch", "--cpu", "--num_processes=1"),
    )
    assert json.loads((checkpoint / "config.json").read_text())["type"] == "safernav"
    assert len(logged(log, "loss")) == 1


HUB_INTERCEPT = textwrap.dedent("""
    import json, sys, types
    from pathlib import Path
    import huggingface_hub
    uploads = []
    def create_repo(self, repo_id, **kwargs):
        return types.SimpleNamespace(repo_id=repo_id)
    def upload_folder(self, *, repo_id, folder_path, allow_patterns=None, **kwargs):
        import fnmatch
        files = sorted(p.relative_to(folder_path).as_posix() for p in Path(folder_path).rglob("*") if p.is_file())
        if allow_patterns:
            files = [f for f in files if any(fnmatch.fnmatch(f, pat) for pat in allow_patterns)]
        card = Path(folder_path, "README.md")
        uploads.append({"repo_id": repo_id, "files": files, "card": card.read_text() if card.exists() else None})
        return types.SimpleNamespace(repo_url=types.SimpleNamespace(url=f"https://hub.invalid/{repo_id}"), oid="0" * 40)
    huggingface_hub.HfApi.create_repo = create_repo
    huggingface_hub.HfApi.upload_folder = upload_folder
    huggingface_hub.RepoCard.validate = lambda self, *a, **k: None   # validation is a Hub API call
    from lerobot.scripts.lerobot_train import main
    try:
        main()
    finally:
        Path(__RECORD__).write_text(json.dumps(uploads))
""")


def test_push_to_hub_uploads_config_weights_processors_and_model_card(tmp_path, sim_dataset):
    record = tmp_path / "uploads.json"
    (tmp_path / "train_and_push.py").write_text(HUB_INTERCEPT.replace("__RECORD__", repr(str(record))))
    run(
        [
            sys.executable,
            str(tmp_path / "train_and_push.py"),
            "--policy.type=safernav",
            "--dataset.repo_id=local/safernav_test",
            f"--dataset.root={sim_dataset}",
            "--steps=1",
            "--batch_size=2",
            "--num_workers=0",
            "--policy.device=cpu",
            SPACING,
            f"--output_dir={tmp_path / 'out'}",
            "--policy.push_to_hub=true",
            "--policy.repo_id=user/safernav-test",
            "--policy.allow_random_backbone=true",
        ],
        cwd=tmp_path,
    )
    uploads = json.loads(record.read_text())
    assert [u["repo_id"] for u in uploads] == ["user/safernav-test"] * 3
    assert uploads[0]["files"] == ["README.md", "config.json", "model.safetensors", "train_config.json"]
    for upload, name in zip(uploads[1:], ("policy_preprocessor", "policy_postprocessor"), strict=True):
        # the pipeline's JSON and the (identity) normalizer's state file, which from_pretrained reads
        assert upload["files"][0] == f"{name}.json"
        assert all(f.startswith(f"{name}_step_") and f.endswith(".safetensors") for f in upload["files"][1:])
    card = uploads[0]["card"]
    assert "SAFER-Nav" in card and "Segmentation-Aware Fine-Tuning" in card
    assert "local/safernav_test" in card and "0.05 m per step" in card
    assert re.search(r"\| loss_safe \| [0-9.]+ \|", card)


def test_from_pretrained_by_repo_id_from_a_prefilled_offline_cache(tmp_path, safernav_from_vint):
    checkpoint, _ = safernav_from_vint
    hub = tmp_path / "hf_home" / "hub"
    snapshot = hub / "models--user--safernav-demo" / "snapshots" / ("a" * 40)
    snapshot.mkdir(parents=True)
    for f in checkpoint.iterdir():
        if f.suffix in (".json", ".safetensors"):
            shutil.copy(f, snapshot / f.name)
    (hub / "models--user--safernav-demo" / "refs").mkdir()
    (hub / "models--user--safernav-demo" / "refs" / "main").write_text("a" * 40)
    script = textwrap.dedent(f"""
        import torch
        from lerobot_safernav.checkpoints.check_checkpoint import load_policy
        by_id, pre, post = load_policy("user/safernav-demo")
        by_path, pre_path, _ = load_policy({str(checkpoint)!r})
        a, b = by_id.state_dict(), by_path.state_dict()
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
        names = [type(s).__name__ for s in pre.steps]
        assert names == [type(s).__name__ for s in pre_path.steps], names
        print("steps", ",".join(names), "equal", len(a))
    """)
    (tmp_path / "by_id.py").write_text(script)
    out = run(
        [sys.executable, str(tmp_path / "by_id.py")],
        cwd=tmp_path,
        env={**ENV, "HF_HOME": str(tmp_path / "hf_home")},
    )
    assert "NavigationObservationProcessorStep" in out and "equal" in out
