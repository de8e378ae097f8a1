"""The study's small pieces: stage markers and resume, training-log parsing, the report's gates."""

import json
from dataclasses import replace
from pathlib import Path

import pytest

from lerobot_safernav.sim.evaluation import study as study_module
from lerobot_safernav.sim.evaluation.study import STAGES, Study, run_study
from lerobot_safernav.sim.evaluation.study_report import gate_lines, pooled, read_training_log
from lerobot_safernav.sim.evaluation.study_scales import SCALES


def test_training_log_steps_are_counted_across_a_resume(tmp_path):
    log = tmp_path / "train.log"
    log.write_text(
        "\n# start step 0\n# log_freq 25\n$ lerobot-train --config_path=a.yaml\n"
        "Training: 1%|... INFO 2026 ot_train.py:641 step:25 smpl:400 ep:5 epch:0.02 loss:1.973 grdn:3.8 lr:6.5e-05 updt_s:2.9 data_s:0.3 loss_dist:155.1 loss_action:2.39\n"
        "INFO step:50 smpl:800 ep:11 epch:0.04 loss:1.078 grdn:4.7 lr:1.9e-04 updt_s:2.7 data_s:0.06 loss_dist:151.4 loss_action:0.64\n"
        "INFO step:75 smpl:1K ep:16 epch:0.07 loss:0.9 grdn:4.7 lr:3.2e-04 updt_s:2.7 data_s:0.06 loss_dist:140.0 loss_action:0.5\n"
        "Killed\n"
        "\n# start step 50\n# log_freq 25\n$ lerobot-train --config_path=last/train_config.json --resume=true\n"
        "INFO step:75 smpl:1K ep:16 epch:0.07 loss:0.8 grdn:4.7 lr:3.2e-04 updt_s:2.7 data_s:0.06 loss_dist:130.0 loss_action:0.4\n"
        "INFO step:1K smpl:16K ep:16 epch:0.07 loss:0.7 grdn:4.7 lr:3.2e-04 updt_s:2.7 data_s:0.06 loss_dist:120.0 loss_action:0.3\n"
    )
    rows = read_training_log(log)
    assert [r["step"] for r in rows] == [
        25,
        50,
        75,
        100,
    ]  # "1K" is step 100 here; the resumed 75 replaces the first
    assert (
        rows[2]["loss"] == 0.8 and rows[0]["lr"] == pytest.approx(6.5e-05) and rows[3]["loss_action"] == 0.3
    )


def test_stages_run_in_order_write_markers_and_are_skipped_once_done(tmp_path, monkeypatch):
    calls = []
    for stage in STAGES:
        monkeypatch.setattr(
            Study, f"stage_{stage}", lambda self, stage=stage: calls.append(stage) or {"ran": stage}
        )
    run_study("demo", tmp_path / "out", tmp_path / "work")
    assert calls == list(STAGES)
    marker = json.loads((tmp_path / "work" / "backbone" / "done.json").read_text())
    assert marker["stage"] == "backbone" and marker["ran"] == "backbone" and marker["seconds"] >= 0
    (tmp_path / "work" / "gates" / "done.json").unlink()  # as if interrupted during the gates
    calls.clear()
    run_study("demo", tmp_path / "out", tmp_path / "work")
    assert calls == ["gates"]
    calls.clear()
    run_study("demo", tmp_path / "out", tmp_path / "work", redo=["benchmark"])
    assert calls == ["benchmark"]
    with pytest.raises(ValueError, match="unknown stages"):
        run_study("demo", tmp_path / "out", tmp_path / "work", stages=["vnit"])


def test_an_interrupted_training_stage_resumes_from_its_last_checkpoint(tmp_path, monkeypatch):
    commands = []

    def fake_run(command, **kwargs):
        commands.append(command)
        return type("Result", (), {"returncode": 0})()

    monkeypatch.setattr(study_module.subprocess, "run", fake_run)
    study = Study(SCALES["demo"], tmp_path / "out", tmp_path / "work")
    study._train("backbone", {"type": "vint"}, "data_free", 40)
    assert any(c.startswith("--config_path=") and c.endswith("train_config.yaml") for c in commands[0])
    last = tmp_path / "work" / "backbone" / "run" / "checkpoints" / "last"
    (last / "pretrained_model").mkdir(parents=True)
    (last / "pretrained_model" / "train_config.json").write_text("{}")
    (last / "training_state").mkdir()
    (last / "training_state" / "training_step.json").write_text('{"step": 20}')
    study._train("backbone", {"type": "vint"}, "data_free", 40)
    assert "--resume=true" in commands[1] and any(
        "checkpoints/last/pretrained_model/train_config.json" in c for c in commands[1]
    )
    log = (tmp_path / "work" / "backbone" / "train.log").read_text()
    assert "# start step 20" in log and log.count("# log_freq 1") == 2


def test_a_training_stage_sets_the_batchnorm_momentum_only_of_a_type_that_has_it(tmp_path, monkeypatch):
    import yaml

    monkeypatch.setattr(
        study_module.subprocess, "run", lambda command, **kw: type("R", (), {"returncode": 0})()
    )
    study = Study(SCALES["full"], tmp_path / "out", tmp_path / "work")
    study._train("backbone", study.backbone_policy(), "data_free", 40)
    study._train("nomad", study.nomad_policy(), "data_free", 40)
    written = {
        stage: yaml.safe_load((tmp_path / "work" / stage / "train_config.yaml").read_text())["policy"]
        for stage in ("backbone", "nomad")
    }
    assert written["backbone"]["type"] == "gnm" and written["backbone"]["batch_norm_momentum"] == 0.01
    assert written["nomad"]["type"] == "nomad" and "batch_norm_momentum" not in written["nomad"]  # GroupNorms


def episode(method, env, success, collisions, progress=19.0):
    return {"method": method, "env": env, "success": success, "collisions": collisions, "progress": progress}


def test_gate_g4_needs_as_many_goals_and_a_third_of_the_collisions():
    episodes = (
        [episode("vint", "TE", True, 3), episode("vint", "CY", False, 3, 4.0)]
        + [episode("safernav", "TE", True, 1), episode("safernav", "CY", True, 0, 18.0)]
        + [episode("vint", "CY-front_approach", False, 9, 1.0)]
    )  # dynamic runs are not pooled
    assert pooled(episodes, "vint") == {
        "trials": 3,
        "goal_rate": pytest.approx(1 / 3),
        "collisions_per_run": 5.0,
        "progress_m": pytest.approx(8.0),
        "wall_contacts_per_run": None,  # episodes recorded before wall contacts were counted apart
    }
    lines, verdicts = gate_lines(None, {"episodes": episodes})
    assert verdicts == {"g4": "passed"}  # 100 % >= 50 %, 0.5 <= 3 / 3
    assert (
        "- G4: SAFER-Nav goal rate 100 %, 0.50 collisions and 18.5 m route progress per run; ViNT 50 %, 3.00 and "
        "11.5 m (goals at least as often; collisions <= 1/3 of ViNT's: yes): **passed**."
    ) in lines
    episodes[3]["collisions"] = 2  # 1.5 > 1.0
    _, verdicts = gate_lines(None, {"episodes": episodes})
    assert verdicts == {"g4": "not reached"}
    assert any("G3" in line and "50 %" in line for line in lines)
    ablation = {
        "episodes": [episode("safernav-direct", "TE", False, 2), episode("safernav-direct", "CY", True, 0)]
    }
    lines, _ = gate_lines(None, {"episodes": episodes}, ablation)
    assert any(
        "direct path only: goal rate 50 %, 1.00 collisions per run over 2 runs" in line for line in lines
    )


def test_gate_g4_is_not_meaningful_while_vint_reaches_no_goal():
    """make demo's case: nobody arrives, SAFER-Nav collides less because it hardly moves."""
    episodes = [episode("vint", "TE", False, 1, 2.0), episode("vint", "CY", False, 1, 3.0)] + [
        episode("safernav", "TE", False, 0, 0.2),
        episode("safernav", "CY", False, 0, 0.4),
    ]
    lines, verdicts = gate_lines(None, {"episodes": episodes})
    assert verdicts == {"g4": "not meaningful"}
    assert (
        "- G4: SAFER-Nav goal rate 0 %, 0.00 collisions and 0.3 m route progress per run; ViNT 0 %, 1.00 and 2.5 m: "
        "**not meaningful**, ViNT reached no goal in 2 runs, and against a baseline that never arrives fewer "
        "collisions can just mean that the robot did not move."
    ) in lines
    assert not any("passed" in line for line in lines)
    episodes[0]["success"] = True  # a baseline that arrives makes the comparison a gate again
    _, verdicts = gate_lines(None, {"episodes": episodes})
    assert verdicts == {"g4": "not reached"}  # SAFER-Nav 0 % < ViNT 50 %


def test_gates_g1_g2_verdicts_name_the_outcome():
    gates = {
        "g1_privileged": {"goal_rate": 0.9, "successes": 9, "trials": 10, "end_reasons": {"goal_node": 9}},
        "g2_topomap": {"goal_rate": 0.5, "successes": 5, "trials": 10, "end_reasons": {"goal_node": 5}},
    }
    lines, verdicts = gate_lines(gates, None)
    assert verdicts == {"g1_privileged": "passed", "g2_topomap": "not reached"}
    assert any(
        line.startswith("- G2") and "5/10 goals (50 %; needs 80 %): **not reached**" in line for line in lines
    )


def test_report_of_a_partial_study_names_the_stages_not_run(tmp_path):
    from lerobot_safernav.sim.evaluation.study_report import write_report

    study = Study(SCALES["demo"], tmp_path / "out", tmp_path / "work")
    study.out.mkdir(parents=True)
    study.mark_done("data_free", 90.0, episodes=3)
    study.mark_done("backbone", 30.0, steps=40)
    info = write_report(study, ["data_free", "backbone", "gates", "benchmark"])
    tables = (study.out / "tables.md").read_text()
    assert "| data_free | 1.5 | episodes=3 |" in tables and "| total | 2.0 | |" in tables
    assert "Not run (no done-marker): gates, benchmark;" in tables
    assert "runs with `seg_cell_batch_norm=True`, `freeze_seg_encoder=True` instead of its config's" in tables
    assert info["minutes"] == 2.0
    assert json.loads((study.out / "results.json").read_text())["stages"]["gates"] is None


def test_training_stages_count_pairs_per_window_from_the_policy_type_or_its_overrides():
    from lerobot_safernav.sim.evaluation.study import pairs_per_window

    assert pairs_per_window({"type": "vint"}) == 16  # ViNT's 8 contexts x 2 goals
    assert pairs_per_window({"type": "nomad"}) == 16
    assert pairs_per_window({"type": "safernav"}) == 1
    assert pairs_per_window({"type": "vint", "contexts_per_window": 4, "goals_per_context": 3}) == 12


def test_every_table_heading_of_the_report_names_the_learned_methods_encoder(tmp_path):
    from dataclasses import replace

    from lerobot_safernav.sim.evaluation.study_report import write_report

    study = Study(
        replace(SCALES["demo"], image_encoder="mobilenet-v3-small"), tmp_path / "out", tmp_path / "w"
    )
    for name in ("benchmark", "ablation", "random"):
        (study.out / name).mkdir(parents=True)
        (study.out / name / "tables.md").write_text(f"| {name} table |\n")
    gates = {
        key: {"goal_rate": 1.0, "successes": 5, "trials": 5, "end_reasons": {}}
        for key in ("g1_privileged", "g2_topomap")
    }
    (study.out / "gates").mkdir()
    (study.out / "gates" / "gates.json").write_text(json.dumps(gates))
    write_report(study, ["gates", "benchmark"])
    headings = [line for line in (study.out / "tables.md").read_text().splitlines() if line.startswith("## ")]
    named = [h for h in headings if h != "## Where the time went"]
    assert len(named) == 4 and all(
        h.endswith("encoders: mobilenet-v3-small; baseline and SAFER-Nav's frozen backbone: GNM)")
        for h in named
    ), headings


def test_the_full_scale_sits_safernav_on_a_given_gnm_and_compares_it_with_gnm_and_gnm_care(
    tmp_path, monkeypatch
):
    """With --backbone-checkpoint: no data_free, no backbone training, the given checkpoint is
    checked (type and encoder, one line), SAFER-Nav trains on it with backbone='gnm', and the
    benchmark's baseline rows are GNM and GNM + CARE on that same checkpoint."""
    from lerobot_safernav.testing.random_policy import random_policy

    gnm, vint = tmp_path / "gnm", tmp_path / "vint"
    random_policy("gnm", image_encoder="conv4").save_pretrained(gnm)
    random_policy("vint", image_encoder="conv4").save_pretrained(vint)
    with pytest.raises(FileNotFoundError, match="--backbone-checkpoint .*nowhere: no config.json there"):
        run_study("full", tmp_path / "o", tmp_path / "w", backbone_checkpoint=tmp_path / "nowhere")
    without_nomad = replace(SCALES["full"], nomad_steps=0)
    assert Study(
        without_nomad, tmp_path / "o", tmp_path / "w", backbone_checkpoint=gnm
    ).stage_data_free() == {"skipped": "backbone given"}
    study = Study(SCALES["full"], tmp_path / "out", tmp_path / "work", backbone_checkpoint=gnm)
    assert study.stage_backbone()["given"] == str(gnm) and study.checkpoint("backbone") == gnm
    with pytest.raises(ValueError, match="is a {'type': 'vint'"):  # at once, before any stage runs
        run_study("full", tmp_path / "o", tmp_path / "w", backbone_checkpoint=vint)
    assert not (tmp_path / "w" / "data_boxes").exists()
    with pytest.raises(
        ValueError,
        match="is a {'type': 'vint', 'image_encoder': 'conv4'} policy; the 'full' "
        "scale's backbone is {'type': 'gnm', 'image_encoder': 'conv4'}",
    ):
        Study(SCALES["full"], tmp_path / "out", tmp_path / "work", backbone_checkpoint=vint)

    trained = {}
    monkeypatch.setattr(
        Study,
        "_train",
        lambda self, stage, policy, data, steps, **kw: trained.update({stage: (policy, data, steps)}) or {},
    )
    study.stage_safernav()
    policy, data, steps = trained["safernav"]
    assert policy["type"] == "safernav" and policy["backbone"] == "gnm" and data == "data_boxes"
    assert policy["vint_checkpoint"] == str(gnm)
    assert (policy["contexts_per_window"], policy["goals_per_context"]) == (4, 2)
    assert policy["seg_cell_batch_norm"] and policy["freeze_seg_encoder"]  # the random-init encoder's fix
    study.stage_safernav_seg()
    ablated = trained["safernav_seg"][0]
    assert ablated["freeze_seg_encoder"] and ablated["use_direct_path"] is False
    benchmarked = {}
    monkeypatch.setattr(
        study_module.Study,
        "_benchmark",
        lambda self, name, methods, settings, seed=None: (
            benchmarked.update({name: (methods, settings, seed)}) or {"trials": 1, "env_steps": 2}
        ),
    )
    study.stage_benchmark()
    methods, settings, seed = benchmarked["benchmark"]
    assert (
        methods
        == [
            "safernav",
            "gnm",
            "gnm+care",
            "nomad",
            "nomad+care",
            "safernav-segmenter",
            "gnm+care-camera",
            "nomad+care-camera",
        ]
        and settings.topomap_every == 6
    )
    # the camera-only rows read the networks of stages segmenter and depth
    assert settings.segmenter == f"distilled:{tmp_path / 'work' / 'segmenter' / 'model'}"
    assert settings.depth == f"distilled:{tmp_path / 'work' / 'depth' / 'model'}"
    # the paper's protocol first (each method's topomap localization), 10 trials; privileged beside it
    assert (settings.localization, settings.trials, seed) == ("policy", 10, None)
    second = benchmarked["benchmark_privileged"]
    assert second[0] == methods and second[1].localization == "privileged" and second[1].trials == 10
    assert (second[1].segmenter, second[1].depth) == (settings.segmenter, settings.depth)
    # SAFER-Nav alone at its further seeds, on the same trials (the same benchmark seed)
    for name in ("benchmark", "benchmark_privileged"):
        for seed in (1001, 1002):
            further = benchmarked[f"{name}/seed{seed}"]
            assert further[0] == ["safernav", "safernav-segmenter"] and further[2] == seed
            assert further[1] == benchmarked[name][1]
    study.stage_random()
    assert benchmarked["random"][0] == ["safernav", "gnm"] and benchmarked["random/seed1002"][0] == [
        "safernav"
    ]


def test_the_full_scale_trains_the_gnm_recovery_recipe_from_scratch_without_a_given_backbone(
    tmp_path, monkeypatch
):
    trained = {}
    monkeypatch.setattr(
        Study,
        "_train",
        lambda self, stage, policy, data, steps, **kw: trained.update({stage: (policy, data, steps)}) or {},
    )
    study = Study(SCALES["full"], tmp_path / "out", tmp_path / "work")
    study.stage_backbone()
    policy, data, steps = trained["backbone"]
    assert policy == {
        "type": "gnm",
        "optimizer_lr": 1e-3,
        "contexts_per_window": 4,
        "goals_per_context": 2,
        "scheduler_warmup_steps": 100,
        "scheduler_decay_steps": 5500,
        "train_on_episode_starts": False,
        "batch_norm_momentum": 0.01,
        "distance_at_episode_ends": True,
    }
    assert (data, steps) == ("data_free", 5500)
    # every closed-loop stage steers to waypoint 1, the demo to ViNT's default 2
    assert study.benchmark_settings().waypoint_index == 1 and study.random_settings().waypoint_index == 1
    demo = Study(SCALES["demo"], tmp_path / "o", tmp_path / "w")
    assert demo.benchmark_settings(localization="policy").waypoint_index == 2
    generated = {}
    import lerobot_safernav.sim.datagen as datagen

    monkeypatch.setattr(
        datagen,
        "generate_dataset",
        lambda root, repo, **kw: (
            generated.update(kw) or type("D", (), {"num_episodes": 1, "num_frames": 2})()
        ),
    )
    study.stage_data_free()
    # 400 expert and 400 recovery runs per robot, the three cameras in one dataset
    assert generated["recovery_runs"] == 1200 and generated["num_episodes"] == 1200
    assert generated["robots"] == ("robomaster", "turtlebot4", "locobot")
    assert generated["layout_kwargs"] == {"length_range": (8.0, 25.0), "max_turns": 4}


def test_the_report_names_the_backbone_policy_in_the_gates(tmp_path):
    gates = {
        "g1_privileged": {"goal_rate": 1.0, "successes": 20, "trials": 20, "end_reasons": {}},
        "g2_topomap": {"goal_rate": 0.5, "successes": 10, "trials": 20, "end_reasons": {}},
    }
    benchmark = {
        "episodes": [
            {"method": "gnm", "env": "TE", "success": True, "collisions": 3, "progress": 12.0},
            {"method": "safernav", "env": "TE", "success": True, "collisions": 1, "progress": 12.0},
        ]
    }
    lines, verdicts = gate_lines(gates, benchmark, baseline=("gnm", "GNM"))
    text = "\n".join(lines)
    assert "- G1 (privileged localization, obstacle-free TE/CY): GNM reached 20/20 goals" in text
    assert "G2 (GNM's topomap localization" in text and "GNM goal rate 100 %, 3.00 collisions per run" in text
    assert verdicts["g4"] == "passed" and "collisions <= 1/3 of GNM's: yes" in text


def test_the_nomad_stage_trains_nomad_as_the_backbone_on_its_data_then_runs_g1s_trials(tmp_path, monkeypatch):
    """NoMaD's rows come from a NoMaD trained like the backbone (data_free, encoder, pairs, rate, schedule)
    at the study's 85x64 frames; its G1 trials are recorded in the stage's marker; a scale without
    nomad_steps skips it (and its benchmark rows)."""
    trained, benchmarked = {}, {}
    monkeypatch.setattr(
        Study,
        "_train",
        lambda self, stage, policy, data, steps, **kw: (
            trained.update({stage: (policy, data, steps)}) or {"steps": steps}
        ),
    )
    import lerobot_safernav.sim.evaluation.benchmark as benchmark_module

    episode = type(
        "R",
        (),
        {"robot": "locobot", "success": True, "collisions": 0, "wall_contacts": 0, "end_reason": "goal_node"},
    )
    monkeypatch.setattr(
        benchmark_module,
        "run_benchmark",
        lambda checkpoints, methods, settings, out: (
            benchmarked.update(checkpoints=checkpoints, methods=methods, settings=settings, out=out)
            or type("Report", (), {"results": [episode()] * 3})()
        ),
    )
    study = Study(SCALES["full"], tmp_path / "out", tmp_path / "work")
    info = study.stage_nomad()
    policy, data, steps = trained["nomad"]
    backbone = study.backbone_policy()
    assert policy["type"] == "nomad" and (data, steps) == ("data_free", 3500)
    assert {k: v for k, v in policy.items() if k in backbone and k != "type"} == {
        k: v for k, v in backbone.items() if k != "type"
    }
    assert (policy["image_height"], policy["image_width"]) == (64, 85)
    assert benchmarked["methods"] == ["nomad"] and benchmarked["checkpoints"] == {
        "nomad": str(tmp_path / "work" / "nomad" / "run" / "checkpoints" / "last" / "pretrained_model")
    }
    settings = benchmarked["settings"]
    assert (settings.localization, settings.obstacles, settings.robots) == (
        "privileged",
        False,
        ["robomaster", "turtlebot4", "locobot"],
    )
    assert info["g1_privileged"]["successes"] == 3 and info["steps"] == 3500
    lines, _ = gate_lines(None, None, nomad_g1=info["g1_privileged"], baseline=("gnm", "GNM"))
    assert "- NoMaD (stage nomad, trained as GNM is) in G1's trials: 3/3 goals (100 %)." in lines[-2]
    assert lines[-1] == "  - by robot: LoCoBot 3/3 goals, 0.00 wall contacts per run."

    trained.clear()
    skipped = Study(replace(SCALES["full"], nomad_steps=0), tmp_path / "o", tmp_path / "w").stage_nomad()
    assert skipped == {"skipped": "the 'full' scale trains no NoMaD"} and not trained


def test_g4_is_judged_again_on_the_random_corridors_with_a_paired_interval():
    """Where the baseline reaches no TE/CY goal, the random stage's corridors still judge G4; the ratio's
    interval pairs the trials (here SAFER-Nav collides a quarter as often on every corridor: [0.25, 0.25])."""
    benchmark = {"episodes": [episode("gnm", "TE", False, 2), episode("safernav", "TE", True, 1)]}

    def run(method, trial, success, collisions):
        return {**episode(method, "RANDOM", success, collisions), "robot": "robomaster", "trial": trial}

    held_out = {
        "episodes": [run("gnm", t, t % 2 == 0, 4 * (t + 1)) for t in range(4)]
        + [run("safernav", t, True, t + 1) for t in range(4)]
    }
    lines, verdicts = gate_lines(None, benchmark, baseline=("gnm", "GNM"), held_out=held_out)
    assert verdicts == {"g4": "not meaningful", "g4_random": "passed"}
    line = next(line for line in lines if line.startswith("- G4 on the 4 randomized"))
    assert "SAFER-Nav goal rate 100 %, 2.50 collisions" in line and "GNM 50 %, 10.00" in line
    assert line.endswith(
        "SAFER-Nav: mean of 1 seed. Collisions per run 0.25 of GNM's, 95 % two-level bootstrap [0.25, 0.25] "
        "over 1 seed and 4 shared corridors."
    )
    held_out["episodes"][-1]["collisions"] = 40  # SAFER-Nav 1 + 2 + 3 + 40 = 46 against 40: > 1/3
    _, verdicts = gate_lines(None, benchmark, baseline=("gnm", "GNM"), held_out=held_out)
    assert verdicts["g4_random"] == "not reached"
    lines, verdicts = gate_lines(
        None, None, baseline=("gnm", "GNM"), held_out={"episodes": held_out["episodes"][:4]}
    )
    assert "g4_random" not in verdicts and not any("randomized" in line for line in lines)


def test_the_ablation_labels_do_not_rename_the_baseline_in_later_lines():
    gates = {
        "g1_privileged": {"goal_rate": 1.0, "successes": 2, "trials": 2, "end_reasons": {}},
        "g2_topomap": {"goal_rate": 1.0, "successes": 2, "trials": 2, "end_reasons": {}},
        "learning_curve": [
            {"step": 1, "pairs": 8, "successes": 2, "trials": 2, "goal_rate": 1.0, "collisions_per_run": 0.0}
        ],
    }
    benchmark = {"episodes": [episode("gnm", "TE", True, 3), episode("safernav", "TE", True, 1)]}
    ablation = {"episodes": [episode("safernav-seg", "TE", True, 1)]}
    lines, _ = gate_lines(gates, benchmark, ablation, baseline=("gnm", "GNM"))
    assert any(line.startswith("GNM's goal rate in the obstacle-free TE/CY") for line in lines)


def test_report_path_is_relative_to_the_repository_root_inside_and_outside_it(tmp_path, monkeypatch):
    from lerobot_safernav.sim.evaluation import benchmark_report
    from lerobot_safernav.sim.evaluation.benchmark_report import relative_paths, report_path

    root = tmp_path / "repo"
    assert report_path(root / "results" / "sim_study", root) == "results/sim_study"
    assert report_path(tmp_path / "scratch" / "work" / "run", root) == "../scratch/work/run"
    monkeypatch.chdir(root.parent)
    assert report_path("repo/outputs/x", root) == "outputs/x"  # a relative path is read from the cwd
    monkeypatch.setattr(benchmark_report, "repository_root", lambda: root)
    marker = {"stage": "backbone", "given": str(root / "ckpt"), "runs": [str(tmp_path / "d"), "gnm", 3]}
    assert relative_paths(marker) == {"stage": "backbone", "given": "ckpt", "runs": ["../d", "gnm", 3]}


def test_the_report_records_the_commands_and_markers_paths_relative_to_the_repository(tmp_path, monkeypatch):
    from lerobot_safernav.sim.evaluation import benchmark_report
    from lerobot_safernav.sim.evaluation.study_report import write_report

    root = tmp_path / "repo"
    monkeypatch.setattr(benchmark_report, "repository_root", lambda: root)
    checkpoint = root / "results" / "backbone" / "pretrained_model"
    study = Study(SCALES["demo"], root / "results" / "study", tmp_path / "scratch" / "work")
    study.backbone_checkpoint = checkpoint  # set after construction, which checks that it is a policy
    study.out.mkdir(parents=True)
    study.mark_done("data_free", 60.0, episodes=3, root=str(study.work / "data_free" / "dataset"))
    study.mark_done("backbone", 0.0, given=str(checkpoint), checkpoint=str(checkpoint))
    write_report(study, ["data_free", "backbone"])
    command = (
        "safernav-sim study --scale demo --out results/study --work ../scratch/work "
        "--backbone-checkpoint results/backbone/pretrained_model"
    )
    results = json.loads((study.out / "results.json").read_text())
    assert results["command"] == command
    assert results["stages"]["data_free"]["root"] == "../scratch/work/data_free/dataset"
    assert results["stages"]["backbone"]["given"] == "results/backbone/pretrained_model"
    tables = (study.out / "tables.md").read_text()
    assert (
        f"Produced by `{command}`" in tables
        and "| backbone | 0.0 | given=results/backbone/pretrained_model |" in tables
    )
    assert str(tmp_path) not in tables and str(tmp_path) not in json.dumps(results)


def test_the_safernav_stage_trains_one_resumable_fine_tune_per_seed(tmp_path, monkeypatch):
    """One lerobot-train per seed of ``safernav_seeds`` (its own folder and seed, the study's --seed
    added), each marked done on its own: a rerun after an interruption trains only the seeds not
    marked; the ablation stages train ``ablation_seeds`` (default: the first seed); --redo forgets the
    seeds' markers too."""
    trained = []
    monkeypatch.setattr(
        Study,
        "_train",
        lambda self, stage, policy, data, steps, seed, folder: (
            trained.append((stage, seed, folder)) or {"steps": steps, "windows": 1, "pairs": 2}
        ),
    )
    scale = replace(SCALES["demo"], safernav_seeds=(1000, 1001, 1002))
    study = Study(scale, tmp_path / "out", tmp_path / "work")
    info = study.stage_safernav()
    assert trained == [("safernav", s, f"seed{s}") for s in (1000, 1001, 1002)]
    assert info["seeds"] == "1000 1001 1002" and info["steps"] == 30
    assert (
        json.loads((tmp_path / "work" / "safernav" / "seed1001" / "done.json").read_text())["part"]
        == "seed1001"
    )
    (tmp_path / "work" / "safernav" / "seed1002" / "done.json").unlink()  # interrupted in the third
    trained.clear()
    study.stage_safernav()
    assert trained == [("safernav", 1002, "seed1002")]
    assert study.checkpoint("safernav", 1001) == (
        tmp_path / "work" / "safernav" / "seed1001" / "run" / "checkpoints" / "last" / "pretrained_model"
    )
    assert study.checkpoint("safernav") == study.checkpoint("safernav", 1000)
    trained.clear()
    study.stage_safernav_direct()
    assert trained == [("safernav_direct", 1000, "seed1000")]
    study.mark_done("safernav", 1.0)
    study.forget("safernav")
    assert not list((tmp_path / "work" / "safernav").glob("**/done.json"))
    with pytest.raises(ValueError, match=r"ablation_seeds \[7\] are not among safernav_seeds \[1000, 1001\]"):
        replace(SCALES["demo"], ablation_seeds=(7,))
    with pytest.raises(ValueError, match="privileged_benchmark=True needs benchmark_localization='policy'"):
        replace(SCALES["demo"], benchmark_localization="privileged")
    # lerobot-train's own seed: the scale's seed plus the study's --seed
    monkeypatch.undo()
    commands = []
    monkeypatch.setattr(
        study_module.subprocess,
        "run",
        lambda c, **kw: commands.append(c) or type("R", (), {"returncode": 0})(),
    )
    Study(scale, tmp_path / "o", tmp_path / "w", seed=5)._train(
        "safernav", {"type": "safernav"}, "data_boxes", 30, seed=1001, folder="seed1001"
    )
    config = (tmp_path / "w" / "safernav" / "seed1001" / "train_config.yaml").read_text()
    assert "seed: 1006" in config and str(tmp_path / "w" / "safernav" / "seed1001" / "run") in config


def test_the_benchmark_runs_safernav_per_seed_on_the_baselines_trials_primary_then_privileged(
    tmp_path, monkeypatch
):
    import lerobot_safernav.sim.evaluation.benchmark as benchmark_module

    calls = []
    monkeypatch.setattr(
        benchmark_module,
        "run_benchmark",
        lambda checkpoints, methods, settings, out: (
            calls.append((checkpoints["safernav"], methods, settings, out))
            or type("Report", (), {"results": []})()
        ),
    )
    study = Study(SCALES["demo"], tmp_path / "out", tmp_path / "work")
    study.stage_benchmark()
    work, out = tmp_path / "work", tmp_path / "out"
    seed_of = {str(study.checkpoint("safernav", s)): s for s in (1000, 1001)}
    assert [(seed_of[c], m, s.localization, o) for c, m, s, o in calls] == [
        (1000, study.benchmark_methods(), "policy", out / "benchmark"),
        (1001, ["safernav", "safernav-segmenter"], "policy", out / "benchmark" / "seed1001"),
        (1000, study.benchmark_methods(), "privileged", out / "benchmark_privileged"),
        (1001, ["safernav", "safernav-segmenter"], "privileged", out / "benchmark_privileged" / "seed1001"),
    ]
    assert calls[0][2].seed == calls[1][2].seed == 0  # the same trials for every seed
    assert sorted(p.parent.name for p in (work / "benchmark").glob("*/done.json")) == [
        "benchmark_privileged_seed1000",
        "benchmark_privileged_seed1001",
        "benchmark_seed1000",
        "benchmark_seed1001",
    ]
    (work / "benchmark" / "benchmark_privileged_seed1001" / "done.json").unlink()
    calls.clear()
    study.stage_benchmark()
    assert [(o, s.localization) for _, _, s, o in calls] == [
        (out / "benchmark_privileged" / "seed1001", "privileged")
    ]
    calls.clear()
    Study(replace(SCALES["demo"], privileged_benchmark=False), out, tmp_path / "w2").stage_benchmark()
    assert [s.localization for _, _, s, _ in calls] == ["policy", "policy"]


def _write_results(folder, episodes, localization="policy"):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "results.json").write_text(
        json.dumps(
            {
                "episodes": episodes,
                "settings": {"localization": localization},
                "static": {},
                "dynamic": {},
                "wall_time_s": 1.0,
            }
        )
    )
    (folder / "tables.md").write_text(f"| {folder.name} {localization} table |\n")


def _run(method, env, trial, success, collisions, walls=0):
    return {
        "method": method,
        "robot": "robomaster",
        "env": env,
        "trial": trial,
        "success": success,
        "collisions": collisions,
        "wall_contacts": walls,
        "progress": 10.0,
    }


def test_the_report_gives_safernavs_seed_mean_with_two_level_intervals_and_the_primary_table_first(tmp_path):
    """Seed 1000 reaches both goals with 1 collision per run, seed 1001 none with 3; GNM 4 per run on the
    same trials: the seed mean is 50 % and 2.00 collisions, 0.50 of GNM's. Trials alike within a seed, so
    the intervals are the seeds' extremes: [0, 100] %, [1.00, 3.00], ratio [0.25, 0.75]."""
    from lerobot_safernav.sim.evaluation.study_report import write_report

    study = Study(SCALES["demo"], tmp_path / "out", tmp_path / "work")
    out = study.out
    gnm = [_run("gnm", env, 0, False, 4, walls=1) for env in ("TE", "CY")]
    first = [_run("safernav", env, 0, True, 1) for env in ("TE", "CY")]
    second = [_run("safernav", env, 0, False, 3) for env in ("TE", "CY")]
    for name, localization in (("benchmark", "policy"), ("benchmark_privileged", "privileged")):
        _write_results(out / name, gnm + first, localization)
        _write_results(out / name / "seed1001", second, localization)
    _write_results(out / "ablation", [_run("safernav-seg", "TE", 0, True, 2)])
    info = write_report(study, ["benchmark", "ablation"])
    tables = (out / "tables.md").read_text()
    row = (
        "| {} ({} localization): TE/CY | 2 seeds: 1000, 1001 | 2 | 50 [0, 100] % | "
        "2.00 [1.00, 3.00] | 0.00 [0.00, 0.00] | 0.50 [0.25, 0.75] | 0 %, 4.00, 1.00 |"
    )
    assert (
        row.format("benchmark", "topomap") in tables
        and row.format("benchmark_privileged", "privileged") in tables
    )
    assert (
        "- benchmark (topomap localization): TE/CY, each seed: seed 1000: 2/2 goals, 1.00 "
        "collisions, 0.00 wall contacts per run; seed 1001: 0/2 goals, 3.00 collisions, 0.00 wall contacts per run."
    ) in tables
    assert (
        "  - SAFER-Nav: mean of 2 seeds: 1000, 1001. Collisions per run 0.50 of GNM's, 95 % two-level bootstrap "
        "[0.25, 0.75] over 2 seeds and 2 paired trials (the interval reaches above 1/3)."
    ) in tables
    assert (
        "- G3 (OOD boxes, all static TE/CY trials pooled): GNM goal rate 0 %, 4.00 collisions per run and 1.00 wall contacts per run over 2 runs."
        in tables
    )
    assert (
        "seg-only branch only: goal rate 100 %, 2.00 collisions per run over 1 runs (1 seed: 1000)." in tables
    )
    # G4 on the seed mean: not meaningful while GNM arrives nowhere, in both tables
    assert info["verdicts"] == {"g4": "not meaningful", "g4_privileged": "not meaningful"}
    headings = [line for line in tables.splitlines() if line.startswith("## ")]
    assert [h.split(" (")[0] for h in headings] == [
        "## Where the time went",
        "## Gates",
        "## SAFER-Nav over its training seeds",
        "## Benchmark, primary: topomap localization",
        "## Benchmark, second table: privileged localization",
        "## Ablation",
    ]
    assert tables.index("| benchmark policy table |") < tables.index(
        "| benchmark_privileged privileged table |"
    )
    assert "SAFER-Nav's rows: training seed 1000; the mean over its 2 seeds: 1000, 1001 is in" in tables
    recorded = json.loads((out / "results.json").read_text())["safernav_seeds"]["benchmark"]
    assert recorded["collisions_per_run"] == 2.0 and recorded["per_seed"]["1001"]["goal_rate"] == 0.0

    # one seed run: the tables say so
    (out / "benchmark" / "seed1001" / "results.json").unlink()
    write_report(study, ["benchmark"])
    tables = (out / "tables.md").read_text()
    assert "SAFER-Nav at training seed 1000 (1 seed)." in tables
    assert "| benchmark (topomap localization): TE/CY | 1 seed: 1000 | 2 | 100 [100, 100] % |" in tables


def _gate(successes, trials, walls=0.0):
    return {
        "trials": trials,
        "successes": successes,
        "goal_rate": successes / trials,
        "collisions_per_run": 0.0,
        "wall_contacts_per_run": walls,
        "end_reasons": {"goal_node": successes},
    }


def test_the_gates_pass_only_where_every_robot_passes():
    """G1 pooled at 28/30 (93 %) but TurtleBot4 at 8/10 fails G1's 90 %; G2 with every robot's goals but
    LoCoBot's 0.20 wall contacts per run fails its 0.1; a record without by_robot is judged pooled."""
    g1 = {
        **_gate(28, 30),
        "by_robot": {"robomaster": _gate(10, 10), "turtlebot4": _gate(8, 10), "locobot": _gate(10, 10)},
    }
    g2 = {
        **_gate(30, 30, walls=0.2 / 3),
        "by_robot": {"robomaster": _gate(10, 10), "turtlebot4": _gate(10, 10), "locobot": _gate(10, 10, 0.2)},
    }
    lines, verdicts = gate_lines({"g1_privileged": g1, "g2_topomap": g2}, None, baseline=("gnm", "GNM"))
    assert verdicts == {"g1_privileged": "not reached", "g2_topomap": "not reached"}
    assert lines[2] == (
        "- G1 (privileged localization, obstacle-free TE/CY): GNM reached 28/30 goals (93 %; needs 90 % on every "
        "robot), 0.00 wall contacts per run (at most 0.1): **not reached**. End reasons: {'goal_node': 28}."
    )
    assert lines[3] == (
        "  - by robot: RoboMaster 10/10 goals (100 %), 0.00 wall contacts per run (at most 0.1): passed; "
        "TurtleBot4 8/10 goals (80 %), 0.00 wall contacts per run (at most 0.1): not reached; "
        "LoCoBot 10/10 goals (100 %), 0.00 wall contacts per run (at most 0.1): passed."
    )
    assert lines[5].endswith(
        "LoCoBot 10/10 goals (100 %), 0.20 wall contacts per run (at most 0.1): not reached."
    )
    g1["by_robot"]["turtlebot4"] = _gate(9, 10)
    g2["by_robot"]["locobot"] = _gate(10, 10, 0.1)
    _, verdicts = gate_lines({"g1_privileged": g1, "g2_topomap": g2}, None)
    assert verdicts == {"g1_privileged": "passed", "g2_topomap": "passed"}
    older = {
        key: {k: v for k, v in g.items() if k != "by_robot"}
        for key, g in (("g1_privileged", g1), ("g2_topomap", g2))
    }
    older["g1_privileged"]["by_robot"] = {}
    lines, verdicts = gate_lines(older, None)
    assert verdicts == {"g1_privileged": "passed", "g2_topomap": "passed"}
    assert not any("by robot" in line for line in lines) and "needs 90 %)" in lines[2]


def test_the_gates_run_on_every_robot_and_summarize_each(tmp_path, monkeypatch):
    import lerobot_safernav.sim.evaluation.benchmark as benchmark_module
    from lerobot_safernav.sim.evaluation.study import goal_rate_summary

    def result(robot, success, walls):
        return type(
            "R",
            (),
            {"robot": robot, "success": success, "collisions": 1, "wall_contacts": walls, "end_reason": "x"},
        )()

    runs = [result("robomaster", True, 0), result("locobot", False, 2), result("locobot", True, 1)]
    summary = goal_rate_summary(type("Report", (), {"results": runs})())
    assert summary["successes"] == 2 and summary["wall_contacts_per_run"] == 1.0
    assert summary["by_robot"] == {
        "robomaster": {
            "trials": 1,
            "successes": 1,
            "goal_rate": 1.0,
            "collisions_per_run": 1.0,
            "wall_contacts_per_run": 0.0,
            "end_reasons": {"x": 1},
        },
        "locobot": {
            "trials": 2,
            "successes": 1,
            "goal_rate": 0.5,
            "collisions_per_run": 1.0,
            "wall_contacts_per_run": 1.5,
            "end_reasons": {"x": 2},
        },
    }
    settings = []
    monkeypatch.setattr(
        benchmark_module,
        "run_benchmark",
        lambda checkpoints, methods, s, out: settings.append(s) or type("Report", (), {"results": runs})(),
    )
    study = Study(SCALES["full"], tmp_path / "out", tmp_path / "work")
    (study.out / "gates").mkdir(parents=True)  # run_benchmark's outputs, not written by the stand-in
    gates = study.stage_gates()
    assert [s.robots for s in settings] == [["robomaster", "turtlebot4", "locobot"]] * 2
    assert [(s.trials, s.obstacles, s.dynamic) for s in settings] == [(5, False, [])] * 2
    assert gates["g2_topomap"]["by_robot"]["locobot"]["goal_rate"] == 0.5


def test_the_camera_only_networks_are_distilled_after_the_fine_tunes_on_the_box_data(tmp_path, monkeypatch):
    """Stages segmenter and depth sit between safernav and benchmark; each runs its distillation's command
    line on data_boxes at the scale's one budget into <work>/<stage>/model, replacing the folder an
    interrupted run left; a scale without distill_steps distils nothing and runs no camera-only rows."""
    assert STAGES.index("safernav") + 1 == STAGES.index("segmenter") == STAGES.index("depth") - 1
    assert STAGES.index("depth") + 1 == STAGES.index("benchmark")
    commands = []
    reports = {
        "distillation.json": {"train_seconds": 6.0, "held_out": {"iou": 0.91234, "rho_mae": 0.01}},
        "depth_distillation.json": {
            "train_seconds": 12.0,
            "held_out": {"care_range": {"abs_rel": 0.2}, "care_angle_mae": 0.05},
        },
    }

    def fake_run(command, **kwargs):
        commands.append(command)
        out = Path(next(c for c in command if c.startswith("--out=")).removeprefix("--out="))
        out.mkdir(parents=True, exist_ok=True)
        for name, report in reports.items():
            (out / name).write_text(json.dumps(report))
        return type("Result", (), {"returncode": 0})()

    monkeypatch.setattr(study_module.subprocess, "run", fake_run)
    study = Study(SCALES["demo"], tmp_path / "out", tmp_path / "work", threads=1, seed=3)
    info = study.stage_segmenter()
    work = tmp_path / "work"
    assert commands[0][1:] == [
        "-m",
        "lerobot_safernav.segmentation.distill_command",
        f"--dataset={work / 'data_boxes' / 'dataset'}",
        f"--out={work / 'segmenter' / 'model'}",
        "--steps=1",
        "--batch-size=4",
        "--eval-every=1",
        "--seed=3",
        "--threads=1",
        "--overwrite",
    ]
    assert info == {
        "checkpoint": str(work / "segmenter" / "model"),
        "steps": 1,
        "batch_size": 4,
        "train_minutes": 0.1,
        "held_out_iou": 0.9123,
        "held_out_rho_mae": 0.01,
    }
    assert study.stage_depth()["held_out_abs_rel_care_range"] == 0.2
    assert commands[1][2] == "lerobot_safernav.segmentation.depth_command"
    # the same data, the same budget
    assert commands[1][3] == commands[0][3] and commands[1][5:] == commands[0][5:]
    full = SCALES["full"]
    assert (full.distill_steps, full.distill_batch_size) == (400, 32)
    # a finished stage is skipped on a rerun; an interrupted one runs again
    for stage in STAGES:
        if stage not in ("segmenter", "depth"):
            study.mark_done(stage, 0.0)
    commands.clear()
    study.mark_done("segmenter", 1.0)
    study.run()
    assert [c[2] for c in commands] == ["lerobot_safernav.segmentation.depth_command"]
    none = Study(replace(SCALES["demo"], distill_steps=0), tmp_path / "o", tmp_path / "w")
    assert none.stage_depth() == {"skipped": "the 'demo' scale distils no camera-only networks"}
    assert none.camera_settings() == {} and "safernav-segmenter" not in none.benchmark_methods()
    assert study.benchmark_methods() == [
        "safernav",
        "gnm",
        "gnm+care",
        "nomad",
        "nomad+care",
        "safernav-segmenter",
        "gnm+care-camera",
        "nomad+care-camera",
    ]


def test_the_report_gives_each_method_in_both_perception_settings(tmp_path):
    """SAFER-Nav: exact masks 2/2 goals at seed 1000 and 0/2 at 1001 (mean 50 %), segmenter masks 1/2 and 1/2
    (50 %), collisions 1 and 3 against 2 and 2; GNM + CARE: exact depth 100 %, camera depth 0 %."""
    from lerobot_safernav.sim.evaluation.study_report import write_report

    study = Study(SCALES["demo"], tmp_path / "out", tmp_path / "work")
    out = study.out
    study.mark_done("segmenter", 60.0, steps=2, batch_size=4, held_out_iou=0.9)
    study.mark_done("depth", 60.0, steps=2, batch_size=4, held_out_abs_rel_care_range=0.25)
    first = [_run("safernav", env, 0, True, 1) for env in ("TE", "CY")]
    first += [_run("safernav-segmenter", env, 0, env == "TE", 2) for env in ("TE", "CY")]
    first += [_run("gnm+care", env, 0, True, 0) for env in ("TE", "CY")]
    first += [_run("gnm+care-camera", env, 0, False, 4, walls=1) for env in ("TE", "CY")]
    second = [_run("safernav", env, 0, False, 3) for env in ("TE", "CY")]
    second += [_run("safernav-segmenter", env, 0, env == "CY", 2) for env in ("TE", "CY")]
    _write_results(out / "benchmark", first)
    _write_results(out / "benchmark" / "seed1001", second)
    write_report(study, ["segmenter", "depth", "benchmark"])
    tables = (out / "tables.md").read_text()
    section = tables[tables.index("## Camera-only setting") :]
    assert (
        "camera-only: SAFER-Nav reads the masks of the floor segmenter distilled in stage `segmenter` (held-out IoU "
        "0.900 against the exact masks) and CARE the depth of the monocular network distilled in stage `depth` "
        "(held-out AbsRel 0.250 within CARE's range), each on `data_boxes` at 2 steps x batch 4."
    ) in section
    assert (
        "| benchmark (topomap localization): TE/CY | SAFER-Nav (2 seeds: 1000, 1001) | 2 | 50 %, 2.00, 0.00 | "
        "50 %, 2.00, 0.00 | +0 pp, +0.00 |"
    ) in section
    assert (
        "| benchmark (topomap localization): TE/CY | GNM + CARE | 2 | 100 %, 0.00, 0.00 | 0 %, 4.00, 1.00 | "
        "-100 pp, +4.00 |"
    ) in section
    recorded = json.loads((out / "results.json").read_text())["camera_only"]
    assert [(r["method"], r["camera_only_method"]) for r in recorded] == [
        ("safernav", "safernav-segmenter"),
        ("gnm+care", "gnm+care-camera"),
    ]
    assert recorded[1]["camera_only_wall_contacts_per_run"] == 1.0
