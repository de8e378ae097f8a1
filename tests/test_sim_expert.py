"""The planner-based expert and the simulated dataset it writes."""

import numpy as np
import pytest

from lerobot_safernav import schema
from lerobot_safernav.sim.world.camera import ROBOTS
from lerobot_safernav.sim.world.expert import run_expert
from lerobot_safernav.sim.world.layouts import cy_layout, random_layout, te_layout
from lerobot_safernav.sim.world.planning import clearance_map, inflation_radius, plan_path
from lerobot_safernav.sim.world.render import Renderer
from lerobot_safernav.sim.world.robot import DiffDriveRobot
from lerobot_safernav.sim.world.scene import KIND_BOX, Appearance, World


def assert_clean_run(layout, rollout, robot):
    spec = ROBOTS[robot]
    assert rollout.reached_goal and rollout.collisions == 0
    assert np.linalg.norm(rollout.positions[-1] - layout.goal) < 0.15
    steps = np.linalg.norm(np.diff(rollout.positions, axis=0), axis=1)
    assert steps.max() <= spec.max_linear_speed * 0.25 + 1e-6, "0.05 m per 4 Hz step at most"
    assert steps.mean() > 0.045, "the expert drives at (nearly) full speed"
    assert np.all(np.abs(rollout.commands[:, 1]) <= spec.max_angular_speed + 1e-12) and np.all(
        rollout.commands[:, 0] >= 0
    )
    # Every recorded footprint is clear of every box (not only "no contact onset").
    bot = DiffDriveRobot(spec, layout.start_pose)
    clearance = min(
        bot.separations(layout.world, np.array([*p, y]))[0].min()
        for p, y in zip(rollout.positions, rollout.yaws)
    )
    assert clearance > 0.02
    assert 0.8 * layout.route_length < rollout.path_length < 1.05 * layout.route_length


@pytest.mark.parametrize(
    "make, robot",
    [(te_layout, "robomaster"), (cy_layout, "robomaster"), (te_layout, "turtlebot4"), (cy_layout, "locobot")],
)
def test_expert_reaches_the_goal_without_collisions(make, robot):
    layout = make(0)
    rollout = run_expert(layout, robot, rng=0, render=False)
    assert_clean_run(layout, rollout, robot)


@pytest.mark.parametrize("scenario", ["cy-corner_appear", "cy-front_approach"])
def test_expert_replans_around_the_moving_robot(scenario):
    from lerobot_safernav.sim.world.layouts import make_layout

    layout = make_layout(scenario, 0)
    rollout = run_expert(layout, "robomaster", rng=0, render=False)
    assert rollout.reached_goal and rollout.collisions == 0
    assert layout.dynamic._trigger_time is not None, "the robot did move into the scene"
    # The same run blind to the robot (planning on the static map only) runs into it.
    blind = run_expert(
        make_layout(scenario, 0), "robomaster", rng=0, render=False, replan_radius=None, max_steps=320
    )
    assert blind.collisions >= 1


def test_expert_avoids_boxes_placed_on_the_route():
    # A corridor straight along +x with boxes straddling the centreline: the expert must swerve.
    layout = random_layout(0, obstacles=False, length_range=(10.0, 10.0), max_turns=0, width_range=(1.8, 1.8))
    for x, y in [(3.0, 0.1), (5.5, -0.1), (8.0, 0.05)]:
        layout.obstacle_ids.append(
            layout.world.add_box(
                (x, y), (0.2, 0.25), 0.0, 0.4, kind=KIND_BOX, appearance=Appearance((0.6, 0.4, 0.2))
            )
        )
    rollout = run_expert(layout, "robomaster", rng=1, render=False, steering_noise=0.0)
    assert_clean_run(layout, rollout, "robomaster")
    near_boxes = [
        np.abs(rollout.positions[np.argmin(np.abs(rollout.positions[:, 0] - x)), 1] - y)
        for x, y in [(3.0, 0.1), (5.5, -0.1), (8.0, 0.05)]
    ]
    assert min(near_boxes) > 0.25 + inflation_radius(ROBOTS["robomaster"]) - 0.05, "passes beside each box"


def test_planned_path_keeps_the_inflation_clearance():
    world = World(Appearance((0.5, 0.5, 0.5)))
    world.add_box((0.0, 1.0), (3.0, 0.05), 0.0, 1.0, kind=KIND_BOX, appearance=world.floor)
    world.add_box((0.0, -1.0), (3.0, 0.05), 0.0, 1.0, kind=KIND_BOX, appearance=world.floor)
    world.add_box(
        (0.0, 0.375), (0.3, 0.575), 0.0, 1.0, kind=KIND_BOX, appearance=world.floor
    )  # leaves y in [-0.95, -0.2]
    spec = ROBOTS["turtlebot4"]
    path = plan_path(world, (-2.5, 0.0), (2.5, 0.0), spec)
    grid = clearance_map(world)
    assert np.all(grid.at(path) > inflation_radius(spec) - 1e-9)
    assert np.all(np.linalg.norm(np.diff(path, axis=0), axis=1) <= 0.05 + 1e-9)
    inflation = inflation_radius(spec)
    assert -0.95 + inflation < path[np.argmin(np.abs(path[:, 0])), 1] < -0.2 - inflation, "through the gap"
    with pytest.raises(RuntimeError, match="no collision-free path"):
        world.add_box(
            (0.0, -0.65), (0.3, 0.3), 0.0, 1.0, kind=KIND_BOX, appearance=world.floor
        )  # leaves 0.15 m
        plan_path(world, (-2.5, 0.0), (2.5, 0.0), spec)


def test_expert_frames_are_the_rendered_views_of_its_poses():
    layout = random_layout(3, length_range=(8.0, 8.5))
    rollout = run_expert(layout, "turtlebot4", rng=3, height=32, width=40)
    assert rollout.rgb.shape == (rollout.num_frames, 32, 40, 3) and rollout.traversable.shape == (
        rollout.num_frames,
        32,
        40,
    )
    renderer = Renderer(ROBOTS["turtlebot4"].camera, 32, 40)
    for t in (0, rollout.num_frames // 2, rollout.num_frames - 1):
        frame = renderer.render(layout.world, (*rollout.positions[t], rollout.yaws[t]))
        assert np.array_equal(frame.traversable, rollout.traversable[t]) and np.array_equal(
            frame.rgb, rollout.rgb[t]
        )


def test_generated_dataset_matches_re_rendered_frames(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_safernav.sim.datagen import episode_layout, generate_dataset, load_sidecar

    root = tmp_path / "sim"
    generate_dataset(
        root,
        "local/sim_test",
        num_episodes=2,
        obstacles=True,
        seed=0,
        height=32,
        width=40,
        layout_kwargs={"length_range": (8.0, 8.5)},
        progress=False,
    )
    sidecar = load_sidecar(root)
    dataset = LeRobotDataset("local/sim_test", root=root)
    frames_per_episode = [e["num_frames"] for e in sidecar["episodes"]]
    assert dataset.num_episodes == 2 and dataset.num_frames == sum(frames_per_episode)
    assert min(frames_per_episode) >= 30 and dataset.fps == 4
    schema.validate_dataset_features(dataset.meta.features)
    assert schema.metric_waypoint_spacing_of(dataset.meta.features) == 0.05
    assert dataset.meta.info.robot_type == "robomaster"
    index = 0
    for entry in sidecar["episodes"]:
        layout = episode_layout(entry)
        renderer = Renderer(ROBOTS[entry["robot"]].camera, entry["height"], entry["width"])
        poses = []
        for t in range(entry["num_frames"]):
            item = dataset[index]
            index += 1
            assert int(item["episode_index"]) == entry["episode_index"] and int(item["frame_index"]) == t
            pose = item[schema.POSE_KEY].numpy().astype(np.float64)
            poses.append(pose)
            if t % 7 == 0 or t == entry["num_frames"] - 1:
                frame = renderer.render(layout.world, pose)
                assert np.array_equal(schema.image_to_mask(item[schema.MASK_KEY].numpy()), frame.traversable)
                stored_rgb = np.round(item[schema.IMAGE_KEY].numpy().transpose(1, 2, 0) * 255).astype(
                    np.uint8
                )
                assert np.array_equal(stored_rgb, frame.rgb)
        poses = np.array(poses)
        assert np.linalg.norm(poses[-1, :2] - layout.goal) < 0.15
        spacing = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1)
        assert spacing.max() <= 0.05 + 1e-6 and spacing.mean() > 0.045
        # Actions are the next waypoints in the robot frame: the first one 0.05 m ahead.
        first_waypoint = dataset[index - entry["num_frames"]][schema.ACTION_KEY].numpy()[:2]
        assert np.linalg.norm(first_waypoint) == pytest.approx(spacing[0], abs=1e-5)


def test_a_dataset_of_several_robots_cycles_their_cameras_and_recoveries_keep_their_corridors_robot(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_safernav.sim.datagen import episode_layout, generate_dataset, load_sidecar
    from lerobot_safernav.sim.world.expert import run_expert

    root = tmp_path / "mixed"
    robots = ("turtlebot4", "locobot")
    generate_dataset(
        root, "local/mixed", num_episodes=3, obstacles=False, robots=robots, seed=2, height=24, width=32,
        frame_stride=4, phases=1, recovery_runs=2, layout_kwargs={"length_range": (8.0, 8.5)}, progress=False,
    )  # fmt: skip
    entries = load_sidecar(root)["episodes"]
    expert = [e for e in entries if "recovery" not in e]
    recovery = [e for e in entries if "recovery" in e]
    assert [e["robot"] for e in expert] == ["turtlebot4", "locobot", "turtlebot4"]
    assert [(e["run"], e["robot"]) for e in recovery] == [(0, "turtlebot4"), (1, "locobot")]
    dataset = LeRobotDataset("local/mixed", root=root)
    assert dataset.meta.info.robot_type == "turtlebot4+locobot"
    # Each episode's frames are its own robot's camera: the last frame re-renders with that camera and
    # differs from the other robot's view of the same pose.
    start = 0
    for entry in entries:
        last = dataset[start + entry["num_frames"] - 1]
        pose = last[schema.POSE_KEY].numpy().astype(np.float64)
        stored = np.round(last[schema.IMAGE_KEY].numpy().transpose(1, 2, 0) * 255).astype(np.uint8)
        own, other = (Renderer(ROBOTS[name].camera, 24, 32).render(episode_layout(entry).world, pose) for name in
                      (entry["robot"], next(r for r in robots if r != entry["robot"])))  # fmt: skip
        assert np.array_equal(stored, own.rgb) and not np.array_equal(stored, other.rgb)
        start += entry["num_frames"]
    # The expert run rendered as run_expert renders it (rendering only the kept frames changes nothing).
    first = expert[0]
    rollout = run_expert(
        episode_layout(first),
        "turtlebot4",
        rng=np.random.default_rng(first["layout_seed"]),
        height=24,
        width=32,
    )
    stored = np.stack(
        [np.round(dataset[i][schema.IMAGE_KEY].numpy().transpose(1, 2, 0) * 255).astype(np.uint8)
         for i in range(first["num_frames"])]
    )  # fmt: skip
    assert np.array_equal(stored, rollout.rgb[::4])


def test_obstacle_free_dataset_has_no_boxes(tmp_path):
    from lerobot_safernav.sim.datagen import generate_dataset, load_sidecar

    dataset = generate_dataset(
        tmp_path / "free",
        "local/sim_free",
        num_episodes=1,
        obstacles=False,
        robots="locobot",
        seed=5,
        height=24,
        width=32,
        layout_kwargs={"length_range": (8.0, 8.5)},
        progress=False,
    )
    entry = load_sidecar(tmp_path / "free")["episodes"][0]
    assert (
        entry["num_boxes"] == 0
        and entry["robot"] == "locobot"
        and dataset.num_frames == entry["num_frames"] >= 30
    )


def test_te_cy_episodes_are_the_benchmarks_obstacle_free_envs_and_re_render(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_safernav.sim.datagen import episode_layout, generate_dataset, load_sidecar
    from lerobot_safernav.sim.world.layouts import make_layout

    root = tmp_path / "tecy"
    generate_dataset(
        root, "local/tecy", num_episodes=2, obstacles=False, seed=3, height=24, width=32,
        frame_stride=4, phases=1, layouts=("te", "cy"), progress=False,
    )  # fmt: skip
    entries = load_sidecar(root)["episodes"]
    assert [e["layout"] for e in entries] == ["te", "cy"] and all(e["layout_kwargs"] == {} for e in entries)
    dataset = LeRobotDataset("local/tecy", root=root)
    start = 0
    for entry in entries:
        layout = episode_layout(entry)
        reference = make_layout(entry["layout"], rng=entry["layout_seed"], obstacles=False)
        assert layout.route_length == reference.route_length == entry["route_length"]
        assert entry["num_boxes"] == 0
        last = dataset[start + entry["num_frames"] - 1]
        frame = Renderer(ROBOTS["robomaster"].camera, 24, 32).render(
            layout.world, last[schema.POSE_KEY].numpy().astype(np.float64)
        )
        assert np.array_equal(schema.image_to_mask(last[schema.MASK_KEY].numpy()), frame.traversable)
        start += entry["num_frames"]
    with pytest.raises(ValueError, match=r"layouts must be some of \('random', 'te', 'cy'\), got \['maze'\]"):
        generate_dataset(tmp_path / "bad", "local/bad", num_episodes=1, obstacles=False, layouts=("maze",))


def test_generate_passes_max_turns_to_the_random_corridors_and_more_turns_give_more_turning_frames(
    monkeypatch, tmp_path
):
    from lerobot_safernav.sim import cli, datagen
    from lerobot_safernav.sim.world.layouts import random_layout

    seen = {}

    def fake_generate(root, repo_id, **kwargs):
        seen.update(kwargs)
        return type("Written", (), {"num_episodes": 0, "num_frames": 0})()

    monkeypatch.setattr(datagen, "generate_dataset", fake_generate)
    cli.main(
        [
            "generate",
            "--root",
            str(tmp_path / "d"),
            "--repo-id",
            "local/d",
            "--episodes",
            "1",
            "--max-turns",
            "4",
            "--recovery-runs",
            "7",
        ]
    )
    assert seen["layout_kwargs"] == {"length_range": (8.0, 25.0), "max_turns": 4}
    assert (seen["recovery_runs"], seen["recovery_context"], seen["recovery_frames"]) == (7, 5, 30)
    turns = {
        n: sum(random_layout(s, obstacles=False, max_turns=n).num_turns for s in range(40)) for n in (2, 4)
    }
    assert turns[4] > 1.3 * turns[2]


def test_recovery_run_veers_towards_the_inner_wall_within_the_context_then_the_expert_recovers():
    from lerobot_safernav.sim.world.expert import recovery_start, turn_arcs_and_signs
    from lerobot_safernav.sim.world.geometry import polyline_arclengths, project_to_polyline

    layout = te_layout(0, obstacles=False)
    arcs, signs = turn_arcs_and_signs(layout)
    assert np.allclose(arcs, polyline_arclengths(layout.route)[1:-1])
    assert list(signs) == [-1.0, -1.0]  # TE turns right twice
    for seed in range(4):
        start, veer = recovery_start(
            layout, np.random.default_rng(seed), lead_in_steps=20, corner_fraction=1.0
        )
        assert veer.start_step + veer.num_steps == 20 and 6 <= veer.num_steps <= 16
        assert veer.angular_speed < 0, "towards a right turn's inner (right) wall"
        assert 0.25 <= -veer.angular_speed * veer.num_steps * 0.25 <= 0.8
        arc, lateral = project_to_polyline(layout.route, start[:2])
        ahead = arcs - (arc + 1.0)  # the veer ends 20 steps x 0.05 m after the start
        assert abs(lateral) < 1e-9 and np.any((ahead >= 0.3 - 1e-9) & (ahead <= 2.5 + 1e-9))
        rollout = run_expert(
            layout,
            "robomaster",
            rng=seed,
            render=False,
            steering_noise=0.0,
            start_pose=start,
            veer=veer,
            max_steps=140,
        )
        end = veer.start_step + veer.num_steps
        turned = rollout.yaws[end] - rollout.yaws[veer.start_step]
        assert turned == pytest.approx(veer.angular_speed * veer.num_steps * 0.25, abs=1e-6)  # float32 poses
        off_route = project_to_polyline(layout.route, rollout.positions[end])[1]
        assert off_route < -0.01, "the veer ends right of the route"
        assert rollout.collisions == 0
        assert abs(project_to_polyline(layout.route, rollout.positions[-1])[1]) < 0.3, "back near the route"


def test_generated_recovery_episodes_follow_the_expert_runs_on_their_corridors(tmp_path):
    import torch
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_safernav.policies.gnm.configuration_gnm import GNMConfig
    from lerobot_safernav.policies.goal_sampling import sample_goals
    from lerobot_safernav.sim.datagen import episode_layout, generate_dataset, load_sidecar
    from lerobot_safernav.sim.world.geometry import project_to_polyline

    root = tmp_path / "rec"
    generate_dataset(
        root, "local/rec", num_episodes=2, obstacles=False, seed=4, height=24, width=32, frame_stride=4, phases=1,
        layout_kwargs={"length_range": (8.0, 9.0)}, recovery_runs=3, recovery_frames=12, progress=False,
    )  # fmt: skip
    entries = load_sidecar(root)["episodes"]
    dataset = LeRobotDataset("local/rec", root=root)
    assert dataset.num_episodes == len(entries) == 5
    runs, recoveries = entries[:2], entries[2:]
    assert all("recovery" not in e for e in runs) and [e["recovery"]["run"] for e in recoveries] == [0, 1, 2]
    seeds = [e["layout_seed"] for e in runs]
    assert [e["layout_seed"] for e in recoveries] == [seeds[0], seeds[1], seeds[0]]
    start = sum(e["num_frames"] for e in runs)
    for entry in recoveries:
        veer = entry["recovery"]["veer"]
        assert veer["start_step"] + veer["num_steps"] == 5 * 4, "the veer ends at the first labelled frame"
        assert 6 < entry["num_frames"] <= 5 + 12 + 1
        layout = episode_layout(entry)
        first_labelled = dataset[start + 5]
        pose = first_labelled[schema.POSE_KEY].numpy().astype(np.float64)
        assert abs(project_to_polyline(layout.route, pose[:2])[1]) > 0.005, "the veer left the route"
        frame = Renderer(ROBOTS["robomaster"].camera, 24, 32).render(layout.world, pose)
        stored = schema.image_to_mask(first_labelled[schema.MASK_KEY].numpy())
        assert np.array_equal(stored, frame.traversable)
        start += entry["num_frames"]
    # Training never takes a veer frame as a pair's current frame: their windows reach before the
    # episode start (train_on_episode_starts=False), so only frame 5 on carries a label.
    config = GNMConfig(contexts_per_window=1, goals_per_context=1, metric_waypoint_spacing=0.2, fps=1)
    windows = LeRobotDataset(
        "local/rec", root=root, delta_timestamps=resolve_delta_timestamps(config, dataset.meta)
    )
    first = sum(e["num_frames"] for e in runs)
    is_pad = torch.stack([windows[first + t][f"{schema.IMAGE_KEY}_is_pad"] for t in range(7)])
    goals = sample_goals(
        is_pad, None, context_size=config.context_size, horizon=config.len_traj_pred, max_goal_distance=config.max_goal_distance,
        min_action_distance=config.min_action_distance, max_action_distance=config.max_action_distance,
    )  # fmt: skip
    assert goals.valid.tolist() == [False] * 5 + [True] * 2


def test_a_recovery_run_without_a_clean_draw_is_reported_and_skipped(tmp_path, monkeypatch, capsys):
    from lerobot_safernav.sim import datagen
    from lerobot_safernav.sim.world.planning import NoPathError

    expert = datagen.run_expert

    def no_path_from_recovery_starts(layout, robot, **kwargs):
        if kwargs.get("start_pose") is not None:
            raise NoPathError("no path from here")
        return expert(layout, robot, **kwargs)

    monkeypatch.setattr(datagen, "run_expert", no_path_from_recovery_starts)
    dataset = datagen.generate_dataset(
        tmp_path / "rec", "local/rec", num_episodes=1, obstacles=False, seed=4, height=24, width=32,
        frame_stride=4, phases=1, layout_kwargs={"length_range": (8.0, 9.0)}, recovery_runs=2, progress=False,
    )  # fmt: skip
    sidecar = datagen.load_sidecar(tmp_path / "rec")
    assert dataset.num_episodes == len(sidecar["episodes"]) == 1
    assert sidecar["skipped_recovery_runs"] == [0, 1]
    assert "recovery run 1 (corridor of run 0): no clean draw in 20 tries, skipped" in capsys.readouterr().out


def test_end_recoveries_veer_in_the_routes_last_metres_and_run_into_the_goal(tmp_path):
    import torch

    from lerobot_safernav.sim.datagen import episode_layout, generate_dataset, load_sidecar
    from lerobot_safernav.sim.world.expert import recovery_start
    from lerobot_safernav.sim.world.geometry import project_to_polyline

    layout = te_layout(0, obstacles=False)
    for seed in range(6):
        start, veer = recovery_start(
            layout, np.random.default_rng(seed), lead_in_steps=20, before_end=(0.5, 3.0)
        )
        arc, lateral = project_to_polyline(layout.route, start[:2])
        veer_ends_at = arc + 20 * 0.25 * 0.2  # the veer ends 20 steps x 0.05 m after the start
        assert abs(lateral) < 1e-9 and 0.5 - 1e-9 <= layout.route_length - veer_ends_at <= 3.0 + 1e-9

    kwargs = dict(
        num_episodes=2, obstacles=False, seed=4, height=24, width=32, frame_stride=4, phases=1,
        layout_kwargs={"length_range": (8.0, 9.0)}, recovery_runs=1, recovery_frames=30, progress=False,
    )  # fmt: skip
    plain = generate_dataset(tmp_path / "plain", "local/plain", **kwargs)
    with_end = generate_dataset(tmp_path / "end", "local/end", end_recovery_runs=2, **kwargs)
    entries = load_sidecar(tmp_path / "end")["episodes"]
    assert [e.get("recovery", {}).get("before_end") for e in entries] == [
        None,
        None,
        None,
        [0.5, 3.0],
        [0.5, 3.0],
    ]
    assert load_sidecar(tmp_path / "end")["skipped_end_recovery_runs"] == []
    # the other episodes do not change: end recoveries draw from their own stream
    frames = plain.num_frames
    assert with_end.num_frames > frames
    for i in (0, frames // 2, frames - 1):
        assert torch.equal(plain[i][schema.IMAGE_KEY], with_end[i][schema.IMAGE_KEY])
    start = frames
    for entry in entries[3:]:
        layout = episode_layout(entry)
        last = with_end[start + entry["num_frames"] - 1][schema.POSE_KEY].numpy().astype(np.float64)
        arc, _ = project_to_polyline(layout.route, last[:2])
        assert layout.route_length - arc < 0.3, "the expert's recovery ran into the goal"
        start += entry["num_frames"]
