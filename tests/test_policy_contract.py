"""The contract every navigation policy type keeps: build from defaults, save and reload, and give the
stored golden losses, actions, distances and blend weights on a fixed batch (as LeRobot's
tests/policies/test_policies.py does for its policies).

Weights are set from each tensor's *name* (a seed per name), not from the construction order, so a
refactor that keeps the parameter names (which checkpoint compatibility needs anyway) must reproduce
the golden numbers exactly; a change of behaviour shows up here. Regenerate the golden file only
for an intended change of the outputs:

    SAFERNAV_UPDATE_GOLDEN=1 .venv/bin/python -m pytest tests/test_policy_contract.py
"""

import dataclasses
import os
import zlib
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from lerobot_safernav import schema
from lerobot_safernav.policies.registry import POLICIES

GOLDEN = Path(__file__).parent / "golden" / "policy_contract.safetensors"
UPDATE = os.environ.get("SAFERNAV_UPDATE_GOLDEN") == "1"
POLICY_TYPES = tuple(POLICIES)  # every registered type (policies/registry.py)


def make_policy(kind: str):
    from lerobot.policies.factory import get_policy_class

    inputs, outputs = schema.policy_features()  # a policy that reads no masks drops them (validate_features)
    policy_cls = get_policy_class(kind)
    assert policy_cls.config_class is POLICIES[kind].config_class
    fields = {f.name for f in dataclasses.fields(policy_cls.config_class)}
    extra = {"allow_random_backbone": True} if "allow_random_backbone" in fields else {}  # random on purpose
    return policy_cls(
        policy_cls.config_class(device="cpu", input_features=inputs, output_features=outputs, **extra)
    )


def set_weights_by_name(policy) -> None:
    """Every tensor from a generator seeded by its name: independent of the construction order."""
    with torch.no_grad():
        for name, tensor in policy.state_dict().items():
            if not tensor.is_floating_point():
                continue
            g = torch.Generator().manual_seed(zlib.crc32(name.encode()))
            noise = torch.randn(tensor.shape, generator=g)
            if name.endswith("running_var"):
                value = 1.0 + 0.1 * noise.abs()
            elif name.endswith(("running_mean", "bias")):
                value = 0.1 * noise
            elif tensor.dim() == 1:  # norm scales
                value = 1.0 + 0.1 * noise
            elif name.endswith("pos_enc"):
                continue  # the fixed sinusoidal encoding ViNT stores
            else:
                fan_in = max(tensor[0].numel(), 1)
                value = noise / fan_in**0.5
            tensor.copy_(value)


def fixed_batch(config, batch: int = 4) -> dict[str, torch.Tensor]:
    """Four LeRobot windows of the policy's own length (its contexts and their goal ranges) and input size."""
    h, w = config.image_height, config.image_width
    g = torch.Generator().manual_seed(7)
    frames = len(config.window_delta_indices())
    masks = torch.ones(batch, frames, 1, h, w)
    masks[:, :, :, 40:, 8:33] = 0.0
    masks[1, :, :, 50:, 50:70] = 0.0
    pad = torch.zeros(batch, frames, dtype=torch.bool)
    pad[3, :2] = True
    return {
        schema.IMAGE_KEY: torch.randn(batch, frames, 3, h, w, generator=g),
        schema.MASK_KEY: masks,
        f"{schema.IMAGE_KEY}_is_pad": pad,
        schema.ACTION_KEY: torch.randn(batch, len(config.action_delta_indices), 20, generator=g) * 0.2,
        "episode_index": torch.tensor([0, 0, 1, 2]),
        "index": torch.tensor([10, 30, 100, 202]),
    }


def observations(config, steps: int = 3):
    h, w = config.image_height, config.image_width
    g = torch.Generator().manual_seed(11)
    goal = torch.randn(1, 3, h, w, generator=g)
    for step in range(steps):
        mask = torch.ones(1, 1, h, w)
        if step > 0:
            mask[..., 48:, 10:45] = 0.0  # an obstacle appears: gamma rises
        yield {
            schema.IMAGE_KEY: torch.randn(1, 3, h, w, generator=g),
            schema.MASK_KEY: mask,
            schema.GOAL_IMAGE_KEY: goal,
        }


def outputs_of(policy) -> dict[str, torch.Tensor]:
    out = {}
    policy.eval()
    torch.manual_seed(0)
    _, info = policy.forward(fixed_batch(policy.config))
    for key in ("loss", "loss_dist", "loss_action", "loss_safe", "loss_dir", "loss_diffusion"):
        if key in info:
            out[f"loss/{key}"] = torch.tensor(info[key], dtype=torch.float64)
    policy.reset()
    actions, distances, gammas = [], [], []
    for obs in observations(policy.config):
        actions.append(
            policy.select_action(
                {k: v for k, v in obs.items() if k != schema.MASK_KEY or policy.config.uses_masks}
            )
        )
        distances.append(policy.last_distance)
        if getattr(policy, "last_gamma", None) is not None:
            gammas.append(policy.last_gamma)
    out["select_action"] = torch.cat(actions)
    out["distance"] = torch.cat(distances)
    if gammas:
        out["gamma"] = torch.cat(gammas)
    return out


@pytest.fixture(scope="module")
def golden():
    if UPDATE:
        return {}
    if not GOLDEN.is_file():
        pytest.fail(f"{GOLDEN} is missing: run with SAFERNAV_UPDATE_GOLDEN=1 once")
    return load_file(str(GOLDEN))


@pytest.fixture(scope="module")
def collected():
    store = {}
    yield store
    if UPDATE and store:
        GOLDEN.parent.mkdir(exist_ok=True)
        save_file({k: v.contiguous() for k, v in store.items()}, str(GOLDEN))


def contract_outputs(kind: str, folder: Path) -> dict[str, torch.Tensor]:
    """Build ``kind`` from defaults, set its weights by name, save it to ``folder``, reload it, and
    return the reloaded policy's outputs on the fixed batch and observations."""
    from lerobot.policies.factory import get_policy_class

    torch.manual_seed(0)
    policy = make_policy(kind)
    set_weights_by_name(policy)
    policy.save_pretrained(folder)
    reloaded = get_policy_class(kind).from_pretrained(folder)
    before, after = policy.state_dict(), reloaded.state_dict()
    assert before.keys() == after.keys()
    assert all(torch.equal(before[k], after[k]) for k in before)
    outputs = outputs_of(reloaded)
    assert outputs["select_action"].shape == (3, 20) and torch.isfinite(outputs["select_action"]).all()
    if "gamma" in outputs:  # a blending policy: the obstacle shows
        assert outputs["gamma"][0].item() == 0.0 and outputs["gamma"][-1].item() > 0.0
    return outputs


@pytest.mark.parametrize("kind", POLICY_TYPES)
def test_policy_builds_saves_reloads_and_gives_the_golden_outputs(kind, golden, collected, tmp_path):
    outputs = contract_outputs(kind, tmp_path / kind)
    if UPDATE:
        collected.update({f"{kind}/{k}": v for k, v in outputs.items()})
        return
    stored = {k.split("/", 1)[1]: v for k, v in golden.items() if k.startswith(f"{kind}/")}
    assert stored, f"no golden outputs of '{kind}': run with SAFERNAV_UPDATE_GOLDEN=1 once"
    assert stored.keys() == outputs.keys()
    for key, value in outputs.items():
        assert torch.allclose(value.double(), stored[key].double(), atol=1e-5, rtol=1e-5), (
            key,
            value,
            stored[key],
        )


@pytest.mark.parametrize("kind", POLICY_TYPES)
def test_a_decay_horizon_beyond_the_run_keeps_the_longer_schedules_learning_rate(kind):
    import math

    import draccus
    from lerobot.optim.schedulers import CosineAnnealingWithWarmupSchedulerConfig, LRSchedulerConfig

    config_class = POLICIES[kind].config_class
    assert isinstance(config_class().get_scheduler_preset(), CosineAnnealingWithWarmupSchedulerConfig)
    preset = config_class(scheduler_warmup_steps=4, scheduler_decay_steps=40).get_scheduler_preset()
    # as lerobot-train saves TrainPipelineConfig.scheduler in train_config.json and reads it on --resume
    holder = dataclasses.make_dataclass("Holder", [("scheduler", LRSchedulerConfig)])
    encoded = draccus.encode(holder(preset))
    assert encoded["scheduler"]["type"] == "cosine_annealing_over_horizon"
    assert draccus.decode(holder, encoded).scheduler == preset
    optimizer = torch.optim.SGD([torch.zeros(1, requires_grad=True)], lr=2.0)
    scheduler = preset.build(optimizer, num_training_steps=10)  # a run of 10 steps
    rates = []
    for _ in range(50):
        rates.append(optimizer.param_groups[0]["lr"])
        optimizer.step()
        scheduler.step()
    assert rates[:5] == pytest.approx([0.0, 0.5, 1.0, 1.5, 2.0])
    assert rates[10] == pytest.approx(2.0 * 0.5 * (1 + math.cos(math.pi * 6 / 36)))  # 1.93, not 0
    assert rates[22] == pytest.approx(1.0)  # half-way through the 36 decay steps
    assert rates[40:] == [0.0] * 10
    with pytest.raises(
        ValueError, match=r"scheduler_decay_steps \(4\) must exceed scheduler_warmup_steps \(4\)"
    ):
        config_class(scheduler_warmup_steps=4, scheduler_decay_steps=4).validate_settings()


@pytest.mark.parametrize("kind", POLICY_TYPES)
def test_goals_behind_beyond_the_context_are_refused_by_the_config(kind):
    config_class = POLICIES[kind].config_class
    context = config_class().context_size  # 5 (ViNT, GNM), 3 (NoMaD)
    config_class(max_goal_behind=context).validate_settings()  # the whole context
    with pytest.raises(
        ValueError, match=rf"max_goal_behind must be within 0..context_size \({context}\), got {context + 1}"
    ):
        config_class(max_goal_behind=context + 1).validate_settings()


@pytest.mark.parametrize("kind", POLICY_TYPES)
def test_distance_at_episode_ends_lets_the_sampler_start_windows_in_the_last_frames(kind):
    config_class = POLICIES[kind].config_class
    assert config_class().drop_n_last_frames == config_class().len_traj_pred
    assert config_class(distance_at_episode_ends=True).drop_n_last_frames == 0
