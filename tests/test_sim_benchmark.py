"""``safernav-sim benchmark``: aggregates as the paper computes them, the tables, the JSON, the
plots, checkpoint roles, and a CLI run end to end (scripted methods, so no training is needed)."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from lerobot_safernav.sim.evaluation.benchmark import aggregate, check_checkpoint_role, trial_seed
from lerobot_safernav.sim.evaluation.benchmark_report import dynamic_table, repository_root, static_table
from lerobot_safernav.sim.evaluation.methods import METHODS
from lerobot_safernav.sim.evaluation.runner import EpisodeResult


def episode(
    method="vint",
    success=True,
    collisions=0,
    path=10.0,
    time=50.0,
    reason=None,
    env="TE",
    wall_contacts=0,
    moving=0,
    seen=None,
):
    empty = np.zeros((0, 2))
    return EpisodeResult(
        method=method,
        robot="robomaster",
        env=env,
        trial=0,
        obstacle_seed=1,
        success=success,
        end_reason=reason or ("goal_node" if success else "stuck"),
        collisions=collisions,
        wall_contacts=wall_contacts,
        moving_obstacle_collisions=moving,
        moving_obstacle_seen=seen,
        path_length=path,
        time=time,
        steps=int(time * 4),
        progress=path,
        distance_to_goal=0.1,
        reference_length=12.0,
        wall_time=1.0,
        trajectory=np.zeros((2, 3)),
        collision_points=empty,
        collision_kinds=[],
        wall_contact_points=empty,
        closest_nodes=np.zeros(1, int),
        gammas=np.zeros(1),
        corrections=np.zeros(1),
        obstacle_xy=empty,
    )


def test_aggregate_follows_the_papers_table_over_successful_runs():
    runs = [
        episode(collisions=1, path=14.0, time=70.0),
        episode(collisions=3, path=16.0, time=90.0),
        episode(success=False, collisions=5),
        episode(success=False, collisions=0, reason="timeout"),
    ]
    a = aggregate(runs)
    assert a["goal_rate"] == 0.5 and a["successes"] == 2 and a["trials"] == 4
    assert a["collisions_per_success"] == 2.0 and a["collisions_per_run"] == 2.25
    assert (
        a["distance_mean"] == 15.0
        and a["distance_std"] == 1.0
        and a["time_mean"] == 80.0
        and a["time_std"] == 10.0
    )
    assert a["trials_with_collision"] == 3 and a["end_reasons"] == {"goal_node": 2, "stuck": 1, "timeout": 1}
    assert a["spl"] == pytest.approx((12 / 14 + 12 / 16) / 4)  # reference path 12 m; failures count 0
    low, high = a["goal_rate_ci95"]
    assert low < 0.5 < high and a["collisions_per_run_ci95"][0] <= 2.25 <= a["collisions_per_run_ci95"][1]
    none = aggregate([episode(success=False, collisions=2)])
    assert none["collisions_per_success"] is None and none["distance_mean"] is None
    one = aggregate([episode(path=12.5)])
    assert one["distance_mean"] == 12.5 and one["distance_std"] is None  # a single run has no spread


def test_tables_are_formatted_like_the_papers():
    agg = {
        "robomaster": {
            "TE": {
                "vint": aggregate([episode(collisions=2, path=14.59, time=80.0), episode(success=False)]),
                "safernav": aggregate([episode(success=False, collisions=1)]),
            }
        }
    }
    table = static_table(agg, ["safernav", "vint"], ["robomaster"], ["te"])
    lines = table.splitlines()
    assert "| **Robot & Model** | TE Goal% | TE #Coll. | TE Dist. (m) | TE Time (s) |" in lines
    assert "| **RoboMaster** | | | | |" in lines
    assert "| SAFER-Nav | 0 | N/A | N/A | N/A |" in lines
    assert "| ViNT | 50 | 2.00 | 14.59 | 80.00 |" in lines
    # Table 2 counts collisions with the moving obstacle among the trials that met it: a box or wall
    # contact is no dynamic-obstacle collision, and a trial that never met it is "not reached", not safe
    runs = [
        episode(collisions=1, moving=1, seen=True),
        episode(seen=True),
        episode(collisions=4, moving=2, seen=True, wall_contacts=3),
        episode(collisions=1, wall_contacts=1, seen=True),  # touched a box, not the robot
        episode(success=False, wall_contacts=2, seen=False),  # stuck at a corner before it came into view
    ]
    dyn = {"robomaster": {"corner_appear": {"vint": aggregate(runs)}}}
    assert "| ViNT | 2/4 (1 not reached) |" in dynamic_table(dyn, ["vint"], "robomaster", ["corner_appear"])
    a = dyn["robomaster"]["corner_appear"]["vint"]
    assert a["trials_with_collision"] == 3 and a["wall_contacts_per_run"] == pytest.approx(6 / 5)
    assert a["trials_with_wall_contact"] == 3 and a["moving_obstacle_met"] == 4


def test_trials_are_paired_across_methods_and_independent_across_envs():
    assert trial_seed(0, "TE", 3, 0) == trial_seed(0, "TE", 3, 0)
    assert (
        len({trial_seed(0, "TE", t, 0) for t in range(10)} | {trial_seed(0, "CY", t, 0) for t in range(10)})
        == 20
    )
    assert trial_seed(0, "TE", 0, 0) != trial_seed(0, "TE", 0, 1) != trial_seed(1, "TE", 0, 0)


def test_checkpoint_roles_check_type_and_ablation_switches(tmp_path):
    from conftest import make_safernav_config

    (tmp_path / "direct").mkdir()
    make_safernav_config(use_seg_only_branch=False)._save_pretrained(tmp_path / "direct")  # config.json only
    assert check_checkpoint_role(tmp_path / "direct", "safernav_direct") == {
        "type": "safernav",
        "use_direct_path": True,
        "use_seg_only_branch": False,
    }
    with pytest.raises(ValueError, match="use_seg_only_branch=False, expected True"):
        check_checkpoint_role(tmp_path / "direct", "safernav")
    with pytest.raises(ValueError, match="a 'safernav' checkpoint, expected 'vint'"):
        check_checkpoint_role(tmp_path / "direct", "vint")


def test_cli_benchmark_writes_tables_json_and_readable_plots(tmp_path, capsys):
    from PIL import Image

    from lerobot_safernav.sim.cli import main

    out = tmp_path / "bench"
    main(
        [
            "benchmark",
            "--out",
            str(out),
            "--methods",
            "oracle,route",
            "--robots",
            "robomaster",
            "--envs",
            "te",
            "--trials",
            "2",
            "--dynamic",
            "front_approach",
            "--dynamic-trials",
            "1",
            "--goal-at-m",
            "7.5",
            "--threads",
            "0",
        ]
    )
    printed = capsys.readouterr().out
    tables = (out / "tables.md").read_text()
    assert tables in printed
    assert "| Oracle planner (privileged) | 100 | 0.00 |" in tables  # reaches the goal, never touches a box
    assert (
        "| **Model** | (ii) Front-approach |" in tables
        # the route ends 7.5 m along, before the approaching robot fills 1 % of a frame: not met, not "safe"
        and "| Oracle planner (privileged) | 0/0 (1 not reached) |" in tables
    )
    results = json.loads((out / "results.json").read_text())
    assert len(results["episodes"]) == 2 * 2 + 2 * 1
    oracle_te = results["static"]["robomaster"]["TE"]["oracle"]
    assert oracle_te["successes"] == 2 and oracle_te["collisions_per_success"] == 0.0
    assert 6.0 < oracle_te["distance_mean"] < 8.0 and oracle_te["time_mean"] == pytest.approx(
        oracle_te["distance_mean"] / 0.2, rel=0.15
    )
    route_te = results["static"]["robomaster"]["TE"]["route"]
    assert (
        route_te["trials_with_collision"] >= 1 and route_te["successes"] < 2
    )  # blind to the boxes on the route
    first = results["episodes"][0]
    assert len(first["trajectory"]) == first["steps"] + 1 and first["method"] == "oracle"
    plots = sorted(p.name for p in (out / "trajectories").iterdir())
    assert plots == [
        "robomaster_CY-front_approach_trial0.png",
        "robomaster_TE_trial0.png",
        "robomaster_TE_trial1.png",
    ]
    for png in [out / "scatter.png", *(out / "trajectories").iterdir()]:
        image = np.asarray(Image.open(png).convert("L"))
        assert min(image.shape) >= 300 and image.std() > 10  # a real picture, not a blank canvas


def test_every_method_has_a_distinct_plot_style():
    styles = [(m.color, m.marker) for m in METHODS.values()]
    assert len(set(styles)) == len(styles) and len({m.color for m in METHODS.values()}) == len(METHODS)


def one_short_trial(out, *checkpoints: str) -> list[str]:
    """``safernav-sim benchmark`` arguments for one 2 m RoboMaster TE trial with a short timeout."""
    return ["benchmark", "--out", str(out), *checkpoints, "--robots", "robomaster", "--envs", "te"] + [
        "--trials",
        "1",
        "--dynamic",
        "none",
        "--goal-at-m",
        "2",
        "--timeout-factor",
        "0.1",
    ]


def test_cli_benchmark_has_the_nomad_rows(tmp_path, capsys):
    """``--nomad CKPT`` adds NoMaD and NoMaD + CARE to every table (a random network: rows, not results)."""
    from lerobot_safernav.sim.cli import main
    from lerobot_safernav.testing.random_policy import random_policy

    random_policy("nomad", seed=0, metric_waypoint_spacing=0.05).save_pretrained(tmp_path / "nomad")
    out = tmp_path / "bench"
    args = one_short_trial(out, "--nomad", str(tmp_path / "nomad"))
    main([*args, "--threads", "0", "--no-plots"])
    tables = (out / "tables.md").read_text()
    assert "| NoMaD |" in tables and "| NoMaD + CARE |" in tables
    results = json.loads((out / "results.json").read_text())
    assert sorted(results["static"]["robomaster"]["TE"]) == ["nomad", "nomad+care"]
    assert results["checkpoints"]["nomad"]["type"] == "nomad"
    # recorded relative to the repository, as committed reports are (benchmark_report.report_path)
    recorded = results["checkpoints"]["nomad"]["path"]
    assert not Path(recorded).is_absolute() and (repository_root() / recorded).resolve() == tmp_path / "nomad"


def test_cli_benchmark_has_the_segmenter_row(tmp_path, capsys):
    """``--safernav CKPT --segmenter distilled:DIR`` adds SAFER-Nav on the segmenter's masks beside SAFER-Nav
    on the exact masks, on the same trials (random networks: rows, not results)."""
    from lerobot_safernav.segmentation.floor_segmenter import FloorSegmenterNet
    from lerobot_safernav.sim.cli import main
    from lerobot_safernav.testing.random_policy import random_policy

    random_policy("safernav", seed=0, metric_waypoint_spacing=0.05).save_pretrained(tmp_path / "safernav")
    torch.manual_seed(0)
    FloorSegmenterNet(64, 85, teacher={"backend": "simulator"}).save_pretrained(tmp_path / "seg")
    out = tmp_path / "bench"
    args = one_short_trial(out, "--safernav", str(tmp_path / "safernav"))
    main([*args, "--segmenter", f"distilled:{tmp_path / 'seg'}", "--threads", "0", "--no-plots"])
    tables = (out / "tables.md").read_text()
    assert "| SAFER-Nav |" in tables and "| SAFER-Nav, segmenter masks |" in tables
    results = json.loads((out / "results.json").read_text())
    assert sorted(results["static"]["robomaster"]["TE"]) == ["safernav", "safernav-segmenter"]
    assert results["checkpoints"]["segmenter"]["backend"] == "distilled"
    assert results["checkpoints"]["segmenter"]["teacher"] == {"backend": "simulator"}
    segmented = [e for e in results["episodes"] if e["method"] == "safernav-segmenter"]
    # masks arrived every step (without them the navigator stops: segmentation_missing, no motion)
    assert len(segmented) == 1 and segmented[0]["path_length"] > 0.05
    with pytest.raises(SystemExit):  # the row without a segmenter: one line
        main([*args, "--methods", "safernav-segmenter", "--threads", "0", "--no-plots"])
    assert "need --segmenter" in capsys.readouterr().err


def test_a_segmented_adapter_leaves_the_masks_to_its_navigator():
    from lerobot_safernav.sim.evaluation.adapters import PolicyAdapter
    from lerobot_safernav.testing.random_policy import random_policy

    class Floor:
        def traversable_masks(self, images, keys=None):
            return [np.ones(im.shape[:2], dtype=bool) for im in images]

    policy = random_policy("safernav", seed=0, metric_waypoint_spacing=0.05)
    segmenter = Floor()
    exact, segmented = PolicyAdapter(policy, "safernav"), PolicyAdapter(policy, "s", segmenter=segmenter)
    obs = type("Obs", (), {"traversable": np.zeros((64, 85), dtype=bool)})()
    assert exact.mask_of(obs) is obs.traversable and segmented.mask_of(obs) is None


def test_the_simulator_renders_at_the_size_the_checkpoints_training_frames_were_stored_at():
    from types import SimpleNamespace

    from lerobot_safernav.sim.evaluation.benchmark import render_size

    def policy(stored, height=64, width=85):
        config = SimpleNamespace(stored_image_size=stored, image_height=height, image_width=width)
        return SimpleNamespace(config=config), None

    assert render_size({"vint": policy([96, 128]), "safernav": policy([96, 128])}) == (96, 128)
    assert render_size({"vint": policy(None)}) == (64, 85)  # recorded before stored_image_size existed
    assert render_size({}) == (64, 85)
    with pytest.raises(ValueError, match=r"different sizes \[\(64, 85\), \(96, 128\)\]"):
        render_size({"vint": policy([96, 128]), "nomad": policy([64, 85], 96, 96)})


def test_the_scatter_draws_every_method_inside_its_axes(tmp_path, monkeypatch):
    """A run that succeeded after 3 collisions, where every mean over all runs is at most 1.6: its
    filled marker sits at 3 (the table's #Coll.) and the axis reaches it."""
    import matplotlib.figure

    from lerobot_safernav.sim.evaluation.benchmark_report import save_scatter, scatter_collisions

    few = aggregate(
        [episode("safernav", collisions=1)] * 4 + [episode("safernav", success=False, collisions=1)]
    )
    one_lucky = aggregate(
        [episode("vint", collisions=3)] + [episode("vint", success=False, collisions=1)] * 4
    )
    none = aggregate([episode("gnm", success=False, collisions=2)])
    assert (one_lucky["collisions_per_run"], scatter_collisions(one_lucky)) == (pytest.approx(1.4), 3.0)
    assert scatter_collisions(none) == 2.0 and scatter_collisions(few) == 1.0
    drawn = {}

    def record(fig, path, **_):
        ax = fig.axes[0]
        drawn["xlim"] = ax.get_xlim()
        drawn["x"] = [float(c.get_offsets()[0][0]) for c in ax.collections]

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", record)
    static = {"robomaster": {"TE": {"safernav": few, "vint": one_lucky, "gnm": none}}}
    save_scatter(tmp_path / "s.png", static, ["safernav", "vint", "gnm"], ["robomaster"], ["te"])
    low, high = drawn["xlim"]
    assert len(drawn["x"]) == 3 and all(low < x < high for x in drawn["x"])
    assert max(drawn["x"]) == pytest.approx(3.0, abs=0.1)  # dodged sideways by 2.5 % of the axis


def tiny_settings(**overrides):
    """One robot, TE cut 2 m along, a short timeout, stuck after 3 s, two trials, no dynamic scenario, no plots;
    privileged localization, so that a random policy drives until it ends stuck instead of claiming the
    goal at its first step."""
    from lerobot_safernav.sim.evaluation.benchmark import BenchmarkSettings

    base = dict(
        robots=["robomaster"],
        envs=["te"],
        trials=2,
        dynamic=[],
        goal_at_m=2.0,
        timeout_factor=0.2,
        stuck_seconds=3.0,
    )
    return BenchmarkSettings(**{**base, "plots": False, "localization": "privileged", **overrides})


@pytest.mark.slow
def test_worker_processes_give_the_sequential_runs_results(tmp_path):
    """``workers=2`` writes the results.json of ``workers=1``, field by field (wall times aside). NoMaD
    draws its DDPM noise from torch's generator, and its two rows run in one process one after the
    other sequentially but each in a fresh worker here, so state carried across batches would show.
    One torch thread in this process and in each worker (the checkpoint's ``cpu_threads``): at another
    thread count torch's kernels may round the last float bits differently."""
    from lerobot_safernav.sim.evaluation.benchmark import run_benchmark
    from lerobot_safernav.testing.random_policy import random_policy

    small = dict(image_encoder="conv4", num_samples=2, num_diffusion_iters=3, down_dims=[16, 32, 64])
    policy = random_policy("nomad", seed=0, metric_waypoint_spacing=0.05, cpu_threads=1, **small)
    policy.save_pretrained(tmp_path / "nomad")
    methods = ["nomad", "nomad+care"]
    runs = {}
    for workers in (1, 2):
        out = tmp_path / f"workers{workers}"
        run_benchmark({"nomad": str(tmp_path / "nomad")}, methods, tiny_settings(workers=workers), out)
        runs[workers] = json.loads((out / "results.json").read_text())
    sequential, parallel = runs[1], runs[2]
    assert [(e["method"], e["trial"]) for e in parallel["episodes"]] == [
        ("nomad", 0),
        ("nomad+care", 0),
        ("nomad", 1),
        ("nomad+care", 1),
    ]
    for one, two in zip(sequential["episodes"], parallel["episodes"], strict=True):
        assert one.keys() == two.keys()
        for key in one.keys() - {"wall_time"}:
            assert one[key] == two[key], (one["method"], one["trial"], key)
    assert sequential.keys() == parallel.keys()
    for key in sequential.keys() - {"episodes", "wall_time_s"}:  # settings, checkpoints, aggregates
        assert sequential[key] == parallel[key], key
    # not vacuous: the robots moved, and the two trials (other layouts, other noise) went differently
    trajectories = [e["trajectory"] for e in sequential["episodes"] if e["method"] == "nomad"]
    assert all(len(t) > 3 for t in trajectories) and trajectories[0] != trajectories[1]


@pytest.mark.slow
def test_a_worker_error_names_the_episodes_in_one_line(tmp_path, capsys):
    from lerobot_safernav.sim.cli import main
    from lerobot_safernav.sim.evaluation.benchmark import EpisodeError, run_benchmark

    with pytest.raises(EpisodeError) as caught:
        run_benchmark(
            {}, ["oracle", "route"], tiny_settings(robots=["robomaster", "nosuch"], workers=2), tmp_path
        )
    assert str(caught.value) == (
        "benchmark episodes method oracle, robot nosuch, env TE, trials 0-1 failed: ValueError: unknown "
        "robot 'nosuch'; expected one of ['locobot', 'robomaster', 'turtlebot4']"
    )
    assert "_run_in_worker" in str(
        caught.value.__cause__
    )  # raised in a worker (its traceback, as the pool passes it)
    args = ["benchmark", "--out", str(tmp_path), "--methods", "oracle", "--robots", "nosuch", "--envs", "te"]
    with pytest.raises(SystemExit) as stop:
        main([*args, "--trials", "1", "--dynamic", "none", "--workers", "2", "--no-plots"])
    assert stop.value.code == 2
    assert capsys.readouterr().err.splitlines()[-1] == (
        "safernav-sim: error: benchmark episodes method oracle, robot nosuch, env TE, trial 0 failed: ValueError: "
        "unknown robot 'nosuch'; expected one of ['locobot', 'robomaster', 'turtlebot4'] [--debug shows the traceback]"
    )
