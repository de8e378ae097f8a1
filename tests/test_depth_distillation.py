"""Camera-only CARE: the depth metrics, the pixel sets they are taken over, the CARE adapter reading a
depth network instead of the exact depth, the benchmark's ``--depth`` rows and ``safernav-distill-depth``."""

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from lerobot_safernav.segmentation.depth_command import main
from lerobot_safernav.segmentation.depth_distillation import (
    care_pixel_groups,
    depth_errors,
    log_depth_targets,
    render_depth_pairs,
)
from lerobot_safernav.segmentation.depth_net import DistilledDepth, MonocularDepthNet, make_depth_source
from lerobot_safernav.sim.evaluation.care import CARE_PARAMS, care_correct
from lerobot_safernav.sim.world.camera import get_robot
from lerobot_safernav.sim.world.layouts import make_layout
from lerobot_safernav.sim.world.render import Renderer
from lerobot_safernav.sim.world.scene import KIND_BOX, Appearance


def test_depth_errors_on_known_arrays():
    pred = np.array([[1.0, 2.0, 4.0, 7.0]])
    exact = np.array([[1.0, 1.0, 4.0, np.inf]])
    errors = depth_errors(pred, exact, np.isfinite(exact))
    assert errors["pixels"] == 3
    assert errors["abs_rel"] == pytest.approx(1 / 3)  # (0 + 1/1 + 0) / 3
    assert errors["rmse"] == pytest.approx(np.sqrt(1 / 3))  # sqrt((0 + 1 + 0) / 3)
    assert errors["delta1"] == pytest.approx(2 / 3)  # 2/1 is not within 1.25
    pred, exact = np.array([1.1, 0.3]), np.array([1.0, 0.4])
    errors = depth_errors(pred, exact, np.ones(2, bool))
    assert errors["abs_rel"] == pytest.approx((0.1 / 1.0 + 0.1 / 0.4) / 2)
    assert errors["rmse"] == pytest.approx(0.1)
    assert errors["delta1"] == pytest.approx(0.5)  # ratios 1.1 and 0.4 / 0.3 = 1.33
    assert depth_errors(np.array([1.0]), np.array([1.0]), np.zeros(1, bool)) == {
        "pixels": 0,
        "abs_rel": None,
        "rmse": None,
        "delta1": None,
    }


def test_log_depth_targets_clamp_and_send_misses_to_the_far_limit():
    targets = log_depth_targets(np.array([np.inf, 0.01, 2.0, 50.0]), 0.05, 20.0)
    np.testing.assert_allclose(targets.numpy(), np.log([20.0, 0.05, 2.0, 20.0]), rtol=1e-6)


def box_ahead(distance=0.8, lateral=0.2, robot="robomaster"):
    """A frame of a straight obstacle-free corridor with one 0.2 m box ``distance`` ahead of the robot
    centre and ``lateral`` to its left: (frame, box id, robot spec)."""
    layout = make_layout("random", 3, obstacles=False, length_range=(6.0, 6.0), max_turns=0)
    x, y, _ = layout.start_pose
    box = layout.world.add_box(
        (x + distance + 0.1, y + lateral),
        (0.1, 0.1),
        0.0,
        0.4,
        kind=KIND_BOX,
        appearance=Appearance((0.8, 0.2, 0.2)),
    )
    spec = get_robot(robot)
    return Renderer(spec.camera, 64, 85).render(layout.world, layout.start_pose), box, spec


def test_care_pixel_groups_are_the_box_pixels_within_range():
    frame, box, spec = box_ahead()
    groups = care_pixel_groups(frame.depth[None], spec.camera, CARE_PARAMS["robomaster"], 20.0)
    obstacles, in_range = groups["care_obstacles"][0], groups["care_range"][0]
    assert obstacles.sum() >= 10
    assert np.all(frame.object_id[obstacles] == box)  # neither floor nor the walls 0.5 m+ away
    assert np.all(in_range[obstacles]) and (in_range & frame.traversable).sum() > 0  # near floor is in range
    assert groups["all"][0].sum() == np.isfinite(frame.depth).sum()
    far, _, _ = box_ahead(distance=3.0)
    far_groups = care_pixel_groups(far.depth[None], spec.camera, CARE_PARAMS["robomaster"], 20.0)
    assert far_groups["care_obstacles"].sum() == 0  # beyond CARE's 1 m threshold


def test_the_held_out_report_reads_each_frame_through_its_own_robots_camera(monkeypatch):
    """A dataset of several robots' cameras: each held-out frame's pixel sets and CARE agreement come from
    its own robot's camera and CARE parameters (TurtleBot4's 1.2 m threshold, RoboMaster's 1 m)."""
    from lerobot_safernav.segmentation import depth_distillation
    from lerobot_safernav.segmentation.depth_distillation import care_agreement, held_out_report

    robots = ["robomaster", "turtlebot4", "turtlebot4", "robomaster"]
    frames = [box_ahead(distance, robot=robot) for distance, robot in zip((0.8, 0.8, 1.1, 1.1), robots)]
    exact = np.stack([frame.depth for frame, _, _ in frames])
    pred = np.where(np.isfinite(exact), exact * 1.3, 20.0).astype(np.float32)
    monkeypatch.setattr(depth_distillation, "predict_depth", lambda model, rgb: pred[: len(rgb)])
    data = {
        "rgb": np.zeros((4, 64, 85, 3), np.uint8),
        "depth": exact,
        "robots": np.array(robots, dtype=object),
    }
    report = held_out_report(SimpleNamespace(max_depth=20.0), data, np.arange(4))
    groups, angles = {}, []
    for name in ("robomaster", "turtlebot4"):
        rows = [i for i, robot in enumerate(robots) if robot == name]
        camera, params = get_robot(name).camera, CARE_PARAMS[name]
        for key, valid in care_pixel_groups(exact[rows], camera, params, 20.0).items():
            groups.setdefault(key, np.zeros(exact.shape, bool))[rows] = valid
        angles.append(len(rows) * care_agreement(pred[rows], exact[rows], camera, params)["care_angle_mae"])
    for key, valid in groups.items():
        assert report[key] == depth_errors(pred, exact, valid)
    one_camera = care_pixel_groups(exact, get_robot("robomaster").camera, CARE_PARAMS["robomaster"], 20.0)
    assert report["care_range"]["pixels"] != int(one_camera["care_range"].sum())
    assert report["care_angle_mae"] == pytest.approx(sum(angles) / 4)
    assert report["robot"] == "robomaster, turtlebot4" and report["frames"] == 4
    assert report["care_proximity_threshold_m"] == {"robomaster": 1.0, "turtlebot4": 1.2}


class ConstantDepth:
    """A stand-in depth network: every pixel at ``metres``; records the frames it was given."""

    def __init__(self, metres):
        self.metres, self.frames = metres, []

    def depth_maps(self, images):
        self.frames += list(images)
        return [np.full(im.shape[:2], self.metres, dtype=np.float32) for im in images]


def straight_chunk():
    steps = np.arange(1, 6)[:, None] * 0.2
    return np.concatenate([steps, np.zeros((5, 1)), np.ones((5, 1)), np.zeros((5, 1))], axis=1)


def test_camera_care_reads_the_network_depth_not_the_exact_one():
    from lerobot_safernav.deploy.commands import Command
    from lerobot_safernav.sim.evaluation.adapters import CareAdapter
    from lerobot_safernav.testing.random_policy import random_policy

    frame, _, spec = box_ahead()
    obs = SimpleNamespace(depth=frame.depth, rgb=frame.rgb)
    chunk = straight_chunk()
    cmd = Command(0.1, 0.0, False, 0, waypoint=chunk[1], chunk=chunk, stepped=True)
    policy = random_policy("gnm", seed=0, metric_waypoint_spacing=0.05)
    far = ConstantDepth(10.0)
    decisions = {}
    for name, depth_model in (("exact", None), ("camera", far)):
        adapter = CareAdapter(policy, name, "robomaster", depth_model=depth_model)
        adapter.task = SimpleNamespace(robot_spec=spec)
        adapter.navigator = SimpleNamespace(config=SimpleNamespace(waypoint_index=1))
        decisions[name] = adapter.decision_from(cmd, obs)
    _, angle, _ = care_correct(chunk, frame.depth, spec.camera, CARE_PARAMS["robomaster"])
    assert abs(angle) > 0.1 and decisions["exact"].correction == pytest.approx(angle)  # the box turns it
    assert decisions["camera"].correction == 0.0  # a far depth everywhere: no obstacle, no correction
    np.testing.assert_allclose(decisions["camera"].chunk, chunk)
    assert len(far.frames) == 1 and far.frames[0] is frame.rgb  # the network saw the rendered frame


def test_the_benchmark_gives_camera_methods_the_depth_network():
    from lerobot_safernav.sim.evaluation.adapters import CareAdapter, LocalizationSettings
    from lerobot_safernav.sim.evaluation.benchmark import make_adapter
    from lerobot_safernav.sim.evaluation.methods import METHODS
    from lerobot_safernav.testing.random_policy import random_policy

    policies = {"gnm": (random_policy("gnm", seed=0, metric_waypoint_spacing=0.05), None)}
    depth = ConstantDepth(10.0)
    settings = LocalizationSettings()
    camera = make_adapter("gnm+care-camera", "robomaster", policies, settings, depth_model=depth)
    exact = make_adapter("gnm+care", "robomaster", policies, settings, depth_model=depth)
    assert isinstance(camera, CareAdapter) and camera.depth_model is depth
    assert isinstance(exact, CareAdapter) and exact.depth_model is None
    with pytest.raises(
        ValueError, match=r"^method gnm\+care-camera needs a depth network \(--depth distilled:DIR\)$"
    ):
        make_adapter("gnm+care-camera", "robomaster", policies, settings)
    assert {m for m, spec in METHODS.items() if spec.camera_depth} == {
        "vint+care-camera",
        "nomad+care-camera",
        "gnm+care-camera",
    }
    assert all(METHODS[m].care for m in METHODS if METHODS[m].camera_depth)


def test_distilled_depth_backend_returns_ranges_at_the_frame_size(tmp_path):
    torch.manual_seed(0)
    MonocularDepthNet(32, 40, max_depth=5.0).save_pretrained(tmp_path / "net")
    backend = make_depth_source(f"distilled:{tmp_path / 'net'}")
    assert isinstance(backend, DistilledDepth) and backend.model.input_size == (32, 40)
    frames = [np.full((48, 60, 3), 90, np.uint8), np.zeros((32, 40, 3), np.uint8)]
    maps = backend.depth_maps(frames)
    assert [m.shape for m in maps] == [(48, 60), (32, 40)]
    assert all(m.dtype == np.float32 and m.min() >= 0.05 and m.max() <= 5.0 for m in maps)
    with pytest.raises(ValueError, match=r"^depth spec 'unidepth:x': expected distilled:PATH_OR_HUB_ID"):
        make_depth_source("unidepth:x")


def test_a_folder_that_is_not_a_depth_network_is_one_clear_error(tmp_path):
    import re

    from lerobot_safernav.segmentation.base import ModelNotAvailableError

    message = f"{tmp_path} is not a distilled depth network folder (no model.safetensors; make one with safernav-distill-depth)"
    with pytest.raises(ModelNotAvailableError, match=f"^{re.escape(message)}$"):
        make_depth_source(f"distilled:{tmp_path}")
    with pytest.raises(
        ModelNotAvailableError, match="^distilled model 'someone/depth-net-not-cached' is not in the local"
    ):
        DistilledDepth("someone/depth-net-not-cached")


def test_distill_depth_refusals_are_one_line(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(SystemExit) as exit_info:
        main(["--dataset", str(tmp_path), "--out", str(out)])
    assert exit_info.value.code == 2
    assert f"{out} exists; pass --overwrite to replace it" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--dataset", str(tmp_path / "none"), "--out", str(tmp_path / "new")])
    assert f"{tmp_path / 'none'} is not a LeRobotDataset (no meta/info.json)" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()


@pytest.fixture(scope="module")
def tiny_sim_dataset(tmp_path_factory):
    from lerobot_safernav.sim.datagen import generate_dataset

    root = tmp_path_factory.mktemp("depth") / "sim"
    generate_dataset(
        root,
        "local/depth_test",
        num_episodes=2,
        obstacles=True,
        seed=0,
        height=32,
        width=40,
        frame_stride=4,
        phases=1,
        layout_kwargs={"length_range": (8.0, 8.5)},
        progress=False,
    )
    return root


@pytest.mark.slow
def test_depth_pairs_are_the_exact_depth_of_the_stored_frames(tiny_sim_dataset, tmp_path, capsys):
    import shutil

    from dataset_conversion.readback import read_frames
    from lerobot_safernav import schema
    from lerobot_safernav.sim.datagen import SIDECAR, episode_layout, load_sidecar

    data = render_depth_pairs(tiny_sim_dataset)
    frames = read_frames(tiny_sim_dataset)
    entry = load_sidecar(tiny_sim_dataset)["episodes"][1]
    row = int(np.flatnonzero(data["episode_index"] == 1)[3])
    rendered = Renderer(get_robot("robomaster").camera, 32, 40).render(
        episode_layout(entry).world, frames[schema.POSE_KEY][row].astype(np.float64)
    )
    np.testing.assert_array_equal(data["depth"][row], rendered.depth)
    np.testing.assert_array_equal(data["rgb"], frames["rgb"])
    assert data["robot"] == "robomaster" and data["depth"].shape == (len(frames["rgb"]), 32, 40)

    # a sidecar that does not describe the dataset (another layout for episode 1) is refused
    bad = tmp_path / "bad"
    shutil.copytree(tiny_sim_dataset, bad)
    sidecar = json.loads((bad / SIDECAR).read_text())
    sidecar["episodes"][1]["layout_seed"] += 1
    (bad / SIDECAR).write_text(json.dumps(sidecar))
    with pytest.raises(SystemExit):
        main(["--dataset", str(bad), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert f"{bad}: frame {int(np.flatnonzero(data['episode_index'] == 1)[0])} (episode 1) differs" in err
    assert f"{SIDECAR} does not describe this dataset" in err
    (bad / SIDECAR).unlink()
    with pytest.raises(SystemExit):
        main(["--dataset", str(bad), "--out", str(tmp_path / "o")])
    assert f"{bad} has no {SIDECAR}" in capsys.readouterr().err


@pytest.mark.slow
def test_depth_pairs_of_several_robots_render_each_episode_through_its_robots_camera(tmp_path):
    from dataset_conversion.readback import read_frames
    from lerobot_safernav import schema
    from lerobot_safernav.sim.datagen import episode_layout, generate_dataset, load_sidecar

    root = tmp_path / "two_robots"
    generate_dataset(
        root,
        "local/depth_two_robots",
        num_episodes=2,
        obstacles=True,
        seed=0,
        robots=("robomaster", "turtlebot4"),
        height=32,
        width=40,
        frame_stride=4,
        phases=1,
        layout_kwargs={"length_range": (8.0, 8.5)},
        progress=False,
    )
    data = render_depth_pairs(root)
    entries = load_sidecar(root)["episodes"]
    assert [e["robot"] for e in entries] == ["robomaster", "turtlebot4"]
    assert data["robot"] == "robomaster, turtlebot4"
    assert data["robots"].tolist() == [entries[e]["robot"] for e in data["episode_index"]]
    row = int(np.flatnonzero(data["episode_index"] == 1)[2])
    pose = read_frames(root)[schema.POSE_KEY][row].astype(np.float64)
    rendered = Renderer(get_robot("turtlebot4").camera, 32, 40).render(episode_layout(entries[1]).world, pose)
    np.testing.assert_array_equal(data["depth"][row], rendered.depth)


@pytest.mark.slow
def test_distill_depth_writes_weights_and_the_held_out_report(tiny_sim_dataset, tmp_path):
    from lerobot_safernav.segmentation.depth_distillation import held_out_report, predict_depth

    out = tmp_path / "depth_net"
    argv = ["--dataset", str(tiny_sim_dataset), "--out", str(out), "--steps", "2", "--batch-size", "4"]
    main([*argv, "--eval-every", "1", "--input-size", "32", "40", "--threads", "1"])
    assert {p.name for p in out.iterdir()} >= {
        "config.json",
        "model.safetensors",
        "depth_distillation.json",
        "README.md",
        "curves.png",
    }
    report = json.loads((out / "depth_distillation.json").read_text())
    data = render_depth_pairs(tiny_sim_dataset)
    val_rows = np.flatnonzero(data["episode_index"] == 1)  # 2 episodes: the last is held out
    assert report["val_episodes"] == [1] and report["held_out"]["frames"] == len(val_rows)
    assert [h["step"] for h in report["history"]] == [1, 2] and "val_abs_rel" in report["history"][1]
    model = DistilledDepth(str(out)).model
    # the saved weights reproduce the report (the metrics are recomputed from the reloaded network)
    again = held_out_report(model, data, val_rows)
    for group in ("care_range", "care_obstacles", "all"):
        assert again[group]["pixels"] == report["held_out"][group]["pixels"]
        assert again[group]["abs_rel"] == pytest.approx(report["held_out"][group]["abs_rel"], rel=1e-5)
        assert again[group]["rmse"] == pytest.approx(report["held_out"][group]["rmse"], rel=1e-5)
    pred = predict_depth(model, data["rgb"][val_rows])
    finite = np.isfinite(data["depth"][val_rows])
    assert report["held_out"]["all"]["pixels"] == int((finite & (data["depth"][val_rows] <= 20.0)).sum())
    assert pred.shape == data["depth"][val_rows].shape
    assert "AbsRel" in (out / "README.md").read_text()


def test_cli_benchmark_has_the_camera_care_row(tmp_path, capsys):
    """``--gnm CKPT --depth distilled:DIR`` adds GNM + CARE on the network's depth beside GNM + CARE on
    the exact depth (random networks: rows, not results)."""
    from lerobot_safernav.sim.cli import main as sim_main
    from lerobot_safernav.testing.random_policy import random_policy

    random_policy("gnm", seed=0, metric_waypoint_spacing=0.05).save_pretrained(tmp_path / "gnm")
    torch.manual_seed(0)
    MonocularDepthNet(64, 85).save_pretrained(tmp_path / "depth")
    out = tmp_path / "bench"
    args = ["benchmark", "--out", str(out), "--gnm", str(tmp_path / "gnm"), "--robots", "robomaster"]
    args += [
        "--envs",
        "te",
        "--trials",
        "1",
        "--dynamic",
        "none",
        "--goal-at-m",
        "2",
        "--timeout-factor",
        "0.1",
    ]
    sim_main([*args, "--depth", f"distilled:{tmp_path / 'depth'}", "--threads", "0", "--no-plots"])
    tables = (out / "tables.md").read_text()
    assert "| GNM + CARE |" in tables and "| GNM + CARE, camera depth |" in tables
    results = json.loads((out / "results.json").read_text())
    assert sorted(results["static"]["robomaster"]["TE"]) == ["gnm", "gnm+care", "gnm+care-camera"]
    assert results["checkpoints"]["depth"]["backend"] == "distilled"
    assert results["settings"]["depth"] == f"distilled:{tmp_path / 'depth'}"
    with pytest.raises(SystemExit):  # the row without a depth network: one line
        sim_main([*args, "--methods", "gnm+care-camera", "--threads", "0", "--no-plots"])
    assert "need --depth" in capsys.readouterr().err
