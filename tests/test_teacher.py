"""Distillation from a trained teacher (``--policy.teacher_path``, ``policies/teacher.py``): the teacher
stays out of the saved student, its term is ViNT's waypoint MSE against its predictions over every
pair, no gradient reaches it, a teacher that cannot label the student's pairs is refused, and weight 0
gives the plain loss. Teachers and students are tiny random-init conv4 policies built here."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from lerobot_safernav import schema
from lerobot_safernav.policies.gnm.modeling_gnm import GNMPolicy
from lerobot_safernav.policies.policy_common import batch_seeded_randomness, training_inputs
from lerobot_safernav.policies.vint.modeling_vint import ViNTPolicy
from lerobot_safernav.testing.random_policy import random_policy

DATA = {"metric_waypoint_spacing": 0.2, "fps": 1.0}  # the committed GNM's data: 1 Hz, 0.2 m per step
LAYOUT = {"contexts_per_window": 2, "goals_per_context": 2, "image_encoder": "conv4"}


@pytest.fixture(scope="module")
def teacher_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("teacher") / "gnm"
    random_policy("gnm", seed=1, image_encoder="conv4", **DATA).save_pretrained(folder)
    return folder


def student(teacher=None, kind="vint", **overrides):
    extra = {} if teacher is None else {"teacher_path": str(teacher)}
    return random_policy(kind, seed=0, **{**DATA, **LAYOUT, **extra, **overrides})


def window_batch(config, windows: int = 3) -> dict[str, torch.Tensor]:
    """LeRobot-like windows of the config's length: the last one ends inside its goal range (padded),
    so the batch holds pairs the expert does not label (negatives, far goals, no horizon)."""
    g = torch.Generator().manual_seed(5)
    frames = len(config.window_delta_indices())
    pad = torch.zeros(windows, frames, dtype=torch.bool)
    pad[-1, config.context_size + 8 :] = True
    return {
        schema.IMAGE_KEY: torch.randn(
            windows, frames, 3, config.image_height, config.image_width, generator=g
        ),
        f"{schema.IMAGE_KEY}_is_pad": pad,
        schema.ACTION_KEY: torch.randn(windows, len(config.action_delta_indices), 20, generator=g) * 0.2,
        "episode_index": torch.arange(windows),
        "index": torch.arange(windows) * 100 + 7,
    }


def test_the_teacher_stays_out_of_the_saved_student_which_loads_and_drives_without_it(tmp_path, teacher_dir):
    distilled, plain = student(teacher_dir), student()
    assert distilled.teacher is not None and plain.teacher is None
    teacher_params = {id(p) for p in distilled.teacher.policy.parameters()}
    assert not teacher_params & {id(p) for p in distilled.get_optim_params()}
    distilled.save_pretrained(tmp_path / "distilled")
    plain.save_pretrained(tmp_path / "plain")
    saved = load_file(tmp_path / "distilled" / "model.safetensors")
    assert saved.keys() == load_file(tmp_path / "plain" / "model.safetensors").keys()
    for name, tensor in distilled.state_dict().items():
        assert torch.equal(saved[name], tensor), name
    recorded = json.loads((tmp_path / "distilled" / "config.json").read_text())
    assert recorded["teacher_path"] == str(teacher_dir.resolve()) and recorded["teacher_weight"] == 0.5

    # a saved student loads its teacher at its first loss (a resumed run), not when it is loaded
    reloaded = ViNTPolicy.from_pretrained(tmp_path / "distilled")
    assert reloaded.teacher is None
    _, info = reloaded.forward(window_batch(reloaded.config))
    assert reloaded.teacher is not None and info["loss_teacher"] > 0

    # ... so it loads and drives with the teacher's folder gone
    shutil.move(teacher_dir, tmp_path / "moved")
    try:
        driven = ViNTPolicy.from_pretrained(tmp_path / "distilled")
        g = torch.Generator().manual_seed(2)
        frame = {
            schema.IMAGE_KEY: torch.randn(1, 3, 64, 85, generator=g),
            schema.GOAL_IMAGE_KEY: torch.randn(1, 3, 64, 85, generator=g),
        }
        assert torch.equal(driven.select_action(frame), distilled.eval().select_action(frame))
    finally:
        shutil.move(tmp_path / "moved", teacher_dir)


@pytest.mark.parametrize("kind", ["vint", "gnm"])
def test_the_loss_with_a_teacher_equals_a_reference_computation(kind, teacher_dir):
    policy = student(teacher_dir, kind=kind, teacher_weight=0.7).eval()  # eval: no dropout to replay
    batch = window_batch(policy.config)
    loss, info = policy.forward(batch)

    # the reference: the same pairs (same batch-seeded draws), each network's direct forward on them
    teacher = GNMPolicy.from_pretrained(teacher_dir).eval()
    with batch_seeded_randomness(batch):
        inputs = training_inputs(batch, policy.config)
    goals = inputs.goals
    with torch.no_grad():
        out = policy.model(inputs.context, inputs.goal)
        target = teacher.model(inputs.context, inputs.goal).action
    assert not goals.action_mask.all() and goals.is_negative.any()  # pairs the expert does not label
    valid, labelled = goals.valid.float(), goals.action_mask.float()
    dist = ((out.distance[:, 0] - goals.distance) ** 2 * valid).sum() / valid.sum()
    action_error = ((out.action - inputs.labels) ** 2).mean(dim=(1, 2))
    action = (action_error * labelled).mean() / (labelled.mean() + 1e-2)
    from_teacher = ((out.action - target) ** 2).mean()  # every pair
    expected = 0.5 * 1e-2 * dist + 0.5 * action + 0.7 * from_teacher
    assert info["loss_teacher"] == pytest.approx(from_teacher.item(), rel=1e-5)
    assert info["loss_action"] == pytest.approx(action.item(), rel=1e-5)
    assert loss.item() == pytest.approx(expected.item(), rel=1e-5)
    assert 0.7 * from_teacher > 0.05 * expected  # the term is not negligible, so the check can fail


def test_no_gradient_reaches_the_teacher_and_training_leaves_it_as_saved(teacher_dir):
    policy = student(teacher_dir).train()
    teacher = policy.teacher.policy
    before = {k: v.clone() for k, v in teacher.state_dict().items()}
    assert not teacher.training  # the student's train() does not reach it
    batch = window_batch(policy.config)
    optimizer = torch.optim.AdamW(policy.get_optim_params(), lr=1e-2)
    for _ in range(2):
        loss, _ = policy.forward(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert all(p.grad is None and not p.requires_grad for p in teacher.parameters())
    for name, tensor in teacher.state_dict().items():  # weights and BatchNorm statistics
        assert torch.equal(tensor, before[name]), name
    # the teacher's term alone moves the student's waypoints
    with batch_seeded_randomness(batch):
        inputs = training_inputs(batch, policy.config)
        out = policy.training_outputs(inputs, batch)
    terms = policy.loss_terms(out, inputs)
    head = policy.model.action_predictor[0].weight
    (grad,) = torch.autograd.grad(terms["loss_teacher"], head)
    assert grad.abs().max() > 0


@pytest.mark.parametrize(
    "name, value, student_value",
    [
        ("context_size", 3, 5),
        ("image_width", 96, 85),
        ("fps", 4.0, 1.0),
        ("metric_waypoint_spacing", 0.25, 0.2),
        ("len_traj_pred", 8, 5),
    ],
)
def test_a_teacher_that_cannot_label_the_students_pairs_is_refused(
    name, value, student_value, teacher_dir, tmp_path
):
    other = tmp_path / "other"
    shutil.copytree(teacher_dir, other)
    config = json.loads((other / "config.json").read_text())
    config[name] = value
    (other / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError) as refusal:
        student(other)
    assert str(refusal.value) == (
        f"--policy.teacher_path={other} has {name}={value} but the student has {name}={student_value}; "
        "a teacher must read the student's (context, goal) pairs and predict its waypoints"
    )


def test_a_masked_teacher_a_negative_weight_and_a_frozen_action_head_are_refused(teacher_dir, tmp_path):
    masked = tmp_path / "masked"
    shutil.copytree(teacher_dir, masked)
    config = json.loads((masked / "config.json").read_text())
    config["input_features"][schema.MASK_KEY] = {"type": "VISUAL", "shape": [1, 64, 85]}
    (masked / "config.json").write_text(json.dumps(config))
    with pytest.raises(ValueError) as refusal:
        student(masked)
    assert str(refusal.value) == (
        f"--policy.teacher_path={masked} is a 'gnm' policy, which reads traversability masks; a teacher "
        "labels (context, goal) pairs alone (e.g. gnm, vint)"
    )
    with pytest.raises(ValueError, match=r"^vint: teacher_weight must be at least 0, got -1.0$"):
        student(teacher_dir, teacher_weight=-1.0)
    student().save_pretrained(tmp_path / "vint")
    with pytest.raises(ValueError) as refusal:
        student(teacher_dir, vint_checkpoint=str(tmp_path / "vint"), train_distance_head_only=True)
    assert str(refusal.value) == (
        "vint: --policy.teacher_path distils waypoints, but train_distance_head_only keeps the action head "
        "frozen; drop one of them"
    )


def test_a_teacher_weight_of_zero_gives_the_plain_loss_and_logs_the_teacher_term(teacher_dir):
    distilled, plain = student(teacher_dir, teacher_weight=0.0).train(), student().train()
    plain.load_state_dict(distilled.state_dict())
    batch = window_batch(plain.config)
    loss, info = distilled.forward(batch)
    plain_loss, plain_info = plain.forward(batch)
    assert torch.equal(loss, plain_loss)
    assert info["loss_teacher"] > 0 and "loss_teacher" not in plain_info  # no teacher: no term computed
    assert {k: v for k, v in info.items() if k != "loss_teacher"} == plain_info


@pytest.mark.slow
def test_lerobot_train_distils_from_a_teacher_and_resumes_with_it(tmp_path, sim_dataset):
    """``lerobot-train --policy.teacher_path``: the checkpoint holds no teacher tensor and records the
    teacher's folder, and a run resumed after step 2 reloads the teacher and ends at the weights of the
    uninterrupted run."""
    fps = json.loads((sim_dataset / "meta" / "info.json").read_text())["fps"]
    teacher = tmp_path / "teacher"
    random_policy(
        "gnm", seed=1, image_encoder="conv4", metric_waypoint_spacing=0.05, fps=fps
    ).save_pretrained(teacher)
    bin_dir = Path(sys.executable).parent
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "PYTHONWARNINGS": "ignore"}

    def run(*args):
        result = subprocess.run(
            [str(bin_dir / "lerobot-train"), *args],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=1200,
        )
        assert result.returncode == 0, result.stderr[-4000:]

    run(
        "--policy.type=vint",
        f"--policy.teacher_path={teacher}",
        "--policy.image_encoder=conv4",
        "--policy.contexts_per_window=2",
        "--policy.metric_waypoint_spacing=0.05",
        "--policy.scheduler_warmup_steps=1",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--dataset.repo_id=local/safernav_test",
        f"--dataset.root={sim_dataset}",
        "--steps=4",
        "--batch_size=2",
        "--num_workers=0",
        "--save_freq=2",
        "--log_freq=1",
        f"--output_dir={tmp_path / 'full'}",
    )
    full = tmp_path / "full" / "checkpoints"
    saved = full / "000004" / "pretrained_model"
    assert json.loads((saved / "config.json").read_text())["teacher_path"] == str(teacher.resolve())
    plain_keys = student(metric_waypoint_spacing=0.05, fps=fps).state_dict().keys()
    assert load_file(saved / "model.safetensors").keys() == plain_keys

    stopped = tmp_path / "stopped"
    shutil.copytree(tmp_path / "full", stopped, symlinks=True)
    shutil.rmtree(stopped / "checkpoints" / "000004")
    (stopped / "checkpoints" / "last").unlink()
    (stopped / "checkpoints" / "last").symlink_to("000002")
    run(
        f"--config_path={stopped / 'checkpoints/last/pretrained_model/train_config.json'}",
        "--resume=true",
        f"--output_dir={stopped}",
    )
    resumed = load_file(stopped / "checkpoints" / "000004" / "pretrained_model" / "model.safetensors")
    uninterrupted = load_file(saved / "model.safetensors")
    for key, tensor in uninterrupted.items():
        assert torch.allclose(resumed[key], tensor, atol=1e-6), key
