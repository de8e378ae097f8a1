"""Incremental encoding equals the naive full recompute (safernav and vint), and encodes each frame once.

Two kinds of check:

* float64: the incremental path computes the same function as ``model(...)`` per candidate, so the
  outputs agree to rounding (1e-10);
* float32, as deployed: the policy's outputs (metric waypoint positions and distances) agree to
  1e-5 (unit headings, renormalized after blending, to 1e-4). In
  network units the float32 action can differ by ~1e-5 between *any* two batchings (the naive path
  batched vs one candidate at a time differs by ~5e-6 already), from oneDNN's batch-size-dependent
  kernels; metres are 0.255 x network units.
"""

import copy
import dataclasses
from collections import deque

import numpy as np
import pytest
import torch

from lerobot_safernav.deploy.commands import NavigatorConfig
from lerobot_safernav.deploy.encoder_cache import IncrementalEncoder, full_recompute
from lerobot_safernav.deploy.navigation import Topomap, candidate_window, chosen_candidate
from lerobot_safernav.deploy.navigator import Navigator
from lerobot_safernav.networks.vint_backbone import metric_waypoints
from lerobot_safernav.testing.random_policy import random_policy

TOL = 1e-5
EXACT = 1e-10
# 20 nodes, radius 1 and no "close" advance: the localization moves at most 2 nodes per step, so
# the goal (node 19) is not reached within the <= 8 steps of a test, whatever the random model says.
FAR_GOAL = NavigatorConfig(radius=1, close_threshold=-np.inf)


def random_frames(n, seed, height=60, width=80):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for _ in range(n)]


def random_mask(seed, height=60, width=80):
    rng = np.random.default_rng(seed)
    mask = np.ones((height, width), dtype=bool)
    top, left = int(rng.integers(20, 50)), int(rng.integers(0, 60))
    mask[top:, left : left + 20] = False  # an obstacle on the floor
    return mask


def far_goal_topomap():
    return Topomap(random_frames(20, seed=7))


@pytest.fixture(scope="module")
def safernav():
    return random_policy("safernav", seed=0)  # BatchNorm calibrated: outputs depend on the inputs


@pytest.fixture(scope="module")
def vint():
    return random_policy("vint", seed=1)


def assert_outputs_equal(a, b, atol):
    assert a.distance.shape == b.distance.shape
    # not vacuous: the candidates' outputs differ (an uncalibrated random model gives ~1e-12)
    assert b.distance.std() > 1e-4 and b.action.std(dim=0).mean() > 1e-4
    assert torch.allclose(a.distance, b.distance, atol=atol, rtol=0)
    assert torch.allclose(a.action, b.action, atol=atol, rtol=0)
    if b.seg_action is None:
        assert a.seg_action is None
    else:
        assert torch.allclose(a.seg_action, b.seg_action, atol=atol, rtol=0)


def window_inputs(navigator):
    window = list(navigator.history)
    context = torch.stack([f.rgb for f in window])
    masks = torch.stack([f.mask for f in window]) if navigator.with_masks else None
    return window, context, masks


@pytest.mark.parametrize("kind", ["safernav", "vint", "gnm"])
def test_incremental_equals_full_recompute_in_float64(kind, safernav, vint):
    fixtures = {"safernav": safernav, "vint": vint}
    policy = copy.deepcopy(fixtures[kind] if kind in fixtures else random_policy(kind, seed=1)).double()
    assert policy.name == kind
    g = torch.Generator().manual_seed(3)
    rgb = torch.randn(7, 3, 64, 85, generator=g, dtype=torch.float64)
    masks = (torch.rand(7, 1, 64, 85, generator=g) > 0.3).double() if kind == "safernav" else None
    goals = torch.randn(2, 3, 64, 85, generator=g, dtype=torch.float64)
    encoder = IncrementalEncoder(policy.model, "eager")
    window = deque(maxlen=6)
    for i in range(7):  # the 7th frame slides the window: frame 0 leaves it and the cache
        window.append(encoder.encode_frame(i, rgb[i : i + 1], None if masks is None else masks[i : i + 1]))
    incremental = encoder.candidates(list(window), goals)
    assert (
        sorted(f.frame_id for f in window) == [1, 2, 3, 4, 5, 6]
        and 0 not in encoder.cache
        and len(encoder.cache) == 6
    )
    assert (incremental.seg_action is None) == (kind != "safernav")
    naive = full_recompute(policy.model, rgb[1:], goals, None if masks is None else masks[1:], batched=False)
    assert_outputs_equal(incremental, naive, EXACT)


@pytest.mark.slow  # exports and runs every encoder backend, ONNX included
def test_float32_outputs_equal_naive_to_1e5_for_every_encoder_backend(safernav, tmp_path, monkeypatch):
    monkeypatch.setenv("SAFERNAV_ONNX_CACHE", str(tmp_path / "onnx"))
    g = torch.Generator().manual_seed(5)
    rgb, goals = torch.randn(6, 3, 64, 85, generator=g), torch.randn(3, 3, 64, 85, generator=g)
    masks = (torch.rand(6, 1, 64, 85, generator=g) > 0.3).float()
    reference = copy.deepcopy(safernav.model)  # the NCHW fp32 path is the reference
    for encoder in (
        reference.backbone.obs_encoder,
        reference.backbone.goal_encoder,
        reference.seg_branch.encoder,
    ):
        encoder.use_channels_last(False)
    assert safernav.model.backbone.obs_encoder.channels_last
    naive = full_recompute(reference, rgb, goals, masks, batched=False)
    spacing = safernav.config.metric_waypoint_spacing
    layout = safernav.model.backbone.obs_encoder._conv_stem.weight.is_contiguous()
    for backend in ("eager", "channels_last", "onnxruntime"):
        encoder = IncrementalEncoder(safernav.model, backend, image_size=(64, 85), context_len=6)
        window = [encoder.encode_frame(i, rgb[i : i + 1], masks[i : i + 1]) for i in range(6)]
        out = encoder.candidates(window, goals)
        assert_outputs_equal(out, naive, atol=5e-5)  # network units
        assert torch.allclose(out.distance, naive.distance, atol=TOL, rtol=0)
        # ONNX Runtime's own float32 kernels (1.32) land up to 1.1e-5 m from torch's on these waypoints
        metric_tol = 2 * TOL if backend == "onnxruntime" else TOL
        for mine, ref in ((out.action, naive.action), (out.seg_action, naive.seg_action)):
            assert torch.allclose(
                metric_waypoints(mine, spacing), metric_waypoints(ref, spacing), atol=metric_tol, rtol=0
            )
    assert (
        safernav.model.backbone.obs_encoder._conv_stem.weight.is_contiguous() == layout
    )  # the policy's weights are untouched
    with pytest.raises(ValueError, match="unknown encoder backend 'onnx'"):
        IncrementalEncoder(safernav.model, "onnx")
    # the export is cached under the weights' fingerprint: five graphs, reused by the next encoder
    (folder,) = (tmp_path / "onnx").iterdir()
    assert sorted(p.name for p in folder.iterdir()) == [
        "decode.onnx",
        "encode_goals.onnx",
        "encode_masks.onnx",
        "encode_observations.onnx",
        "refine_masks.onnx",
    ]
    stamps = {p: p.stat().st_mtime_ns for p in folder.iterdir()}
    IncrementalEncoder(safernav.model, "onnxruntime", image_size=(64, 85), context_len=6)
    assert {p: p.stat().st_mtime_ns for p in folder.iterdir()} == stamps


@pytest.mark.slow  # exports the encoders to ONNX twice
def test_onnxruntime_navigator_follows_the_torch_one(vint, tmp_path, monkeypatch):
    """vint (no masks) through the Navigator: the same commands as torch's to 1e-5; a changed
    weight gets a new export, never the stale one."""
    monkeypatch.setenv("SAFERNAV_ONNX_CACHE", str(tmp_path / "onnx"))
    topomap = far_goal_topomap()
    navigators = [
        Navigator(vint, topomap, config=dataclasses.replace(FAR_GOAL, encoder_backend=backend))
        for backend in ("eager", "onnxruntime")
    ]
    for i, frame in enumerate(random_frames(4, seed=3)):
        torch_cmd, onnx_cmd = (nav.step(frame, 0.25 * i) for nav in navigators)
        assert onnx_cmd.stepped and onnx_cmd.closest_node == torch_cmd.closest_node
        assert np.allclose(onnx_cmd.distances, torch_cmd.distances, atol=TOL, rtol=0)
        assert np.allclose(onnx_cmd.chunk[:, :2], torch_cmd.chunk[:, :2], atol=TOL, rtol=0)
    changed = copy.deepcopy(vint)
    with torch.no_grad():
        changed.model.backbone.goal_encoder._conv_stem.weight.mul_(1.01)
    Navigator(changed, topomap, config=dataclasses.replace(FAR_GOAL, encoder_backend="onnxruntime"))
    assert len(list((tmp_path / "onnx").iterdir())) == 2


def test_navigator_decision_equals_naive_step(safernav):
    """The command of a step is what the naive path's outputs give after blending and localization."""
    from lerobot_safernav.safety.blending import blend_actions

    config = NavigatorConfig(radius=1, start_node=2, close_threshold=-np.inf)
    navigator = Navigator(safernav, far_goal_topomap(), config=config)
    for i, frame in enumerate(random_frames(3, seed=5)):
        start_node = navigator.closest_node
        cmd = navigator.step(frame, 0.25 * i, mask=random_mask(10 + i))
    _, context, masks = window_inputs(navigator)
    assert cmd.stepped and cmd.candidate_start == max(start_node - 1, 0)
    nodes = range(cmd.candidate_start, cmd.candidate_start + len(cmd.distances))
    naive = full_recompute(safernav.model, context, navigator.goals.images[nodes.start : nodes.stop], masks)
    np.testing.assert_allclose(cmd.distances, naive.distance[:, 0].numpy(), atol=TOL)
    blended = blend_actions(naive.action, naive.seg_action, torch.tensor([cmd.gamma]))
    expected = metric_waypoints(blended, safernav.config.metric_waypoint_spacing).numpy()
    followed, _ = chosen_candidate(naive.distance[:, 0].numpy(), navigator.config.close_threshold)
    # positions in metres to 1e-5; the unit headings (renormalized after blending) to 1e-4
    np.testing.assert_allclose(cmd.chunk[:, :2], expected[followed, :, :2], atol=TOL)
    np.testing.assert_allclose(cmd.chunk[:, 2:], expected[followed, :, 2:], atol=10 * TOL)
    np.testing.assert_array_equal(cmd.waypoint, cmd.chunk[navigator.config.waypoint_index])


def test_each_context_frame_is_encoded_once(safernav, monkeypatch):
    model = safernav.model
    calls = {"obs": [], "seg": [], "goal": []}
    obs_fn, seg_fn, goal_fn = (
        model.backbone.encode_frames,
        model.seg_branch.encode_frames,
        model.backbone.encode_goals,
    )
    monkeypatch.setattr(
        model.backbone, "encode_frames", lambda x: calls["obs"].append(x.shape[0]) or obs_fn(x)
    )
    monkeypatch.setattr(
        model.seg_branch, "encode_frames", lambda x: calls["seg"].append(x.shape[0]) or seg_fn(x)
    )
    monkeypatch.setattr(
        model.backbone, "encode_goals", lambda c, g: calls["goal"].append(c.shape[0]) or goal_fn(c, g)
    )
    config = NavigatorConfig(
        radius=1, close_threshold=-np.inf, max_mask_age_frames=5, encoder_backend="eager"
    )
    navigator = Navigator(safernav, far_goal_topomap(), config=config)
    expected_candidates = []
    for i, mask in enumerate(
        [random_mask(0), None, random_mask(2), random_mask(3), None, None, None, random_mask(7)]
    ):
        expected_candidates.append(len(candidate_window(navigator.closest_node, 1, navigator.goal_node)))
        assert navigator.step(random_frames(1, seed=30 + i)[0], 0.25 * i, mask=mask).stepped
    assert calls["obs"] == [1] * 8  # one new frame per step, never the 6-frame window
    assert calls["seg"] == [1] * 4  # only new masks; held masks reuse their tokens
    assert calls["goal"] == expected_candidates  # one goal-fusion batch per step over the window's nodes
    assert len(navigator.encoder.cache) == 6 and sorted(f.frame_id for f in navigator.history) == [
        2,
        3,
        4,
        5,
        6,
        7,
    ]


def test_bfloat16_encoders_stay_close_to_float32(safernav):
    """encoder_dtype="bfloat16" is a different (faster) computation: close to float32, not equal."""
    g = torch.Generator().manual_seed(8)
    rgb, goals = torch.randn(6, 3, 64, 85, generator=g), torch.randn(4, 3, 64, 85, generator=g)
    masks = (torch.rand(6, 1, 64, 85, generator=g) > 0.3).float()
    outputs = {}
    for dtype in ("float32", "bfloat16"):
        encoder = IncrementalEncoder(safernav.model, "eager", dtype)
        window = [encoder.encode_frame(i, rgb[i : i + 1], masks[i : i + 1]) for i in range(6)]
        outputs[dtype] = encoder.candidates(window, goals)
    fp32, bf16 = outputs["float32"], outputs["bfloat16"]
    assert bf16.distance.dtype == torch.float32  # the decoder and heads run in float32
    assert not torch.equal(fp32.action, bf16.action)
    assert (fp32.distance - bf16.distance).abs().max() < 0.05
    assert (fp32.action - bf16.action).abs().max() < 0.1 and (
        fp32.seg_action - bf16.seg_action
    ).abs().max() < 0.1
    with pytest.raises(ValueError, match="unknown encoder dtype 'float16'"):
        IncrementalEncoder(safernav.model, "eager", "float16")
