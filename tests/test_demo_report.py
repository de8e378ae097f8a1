"""The demo's report writer (``safernav-sim demo``'s ``report.md``) on tiny inputs."""

import re

import pytest

from lerobot_safernav.sim.evaluation.demo_report import write_demo_report


def aggregate(successes, trials, collisions_per_run):
    return {
        "successes": successes,
        "trials": trials,
        "goal_rate": successes / trials,
        "collisions_per_run": collisions_per_run,
    }


def inputs(tmp_path):
    for name in ("gates/te.png", "gates/cy.png", "random/c0.png", "video/run.mp4"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b"x")
    return dict(
        command="safernav-sim demo --out OUT --work WORK",
        backbone="results/sim_study/backbone_episode_ends/pretrained_model_003500",
        backbone_label="GNM",
        drives={
            "privileged": {"TE": aggregate(3, 3, 0.0), "CY": aggregate(2, 3, 1.33)},
            "own topomap": {"TE": aggregate(1, 3, 0.67), "CY": aggregate(3, 3, 2.0)},
        },
        finetune={
            "steps": 123,
            "pairs": 15744,
            "episodes": 17,
            "frames": 901,
            "seconds": 150.0,
            "loss": None,
        },
        comparison={"SAFER-Nav": aggregate(7, 11, 0.45), "GNM": aggregate(4, 11, 1.82)},
        drive_pictures=[("TE trial 0", "gates/te.png"), ("CY trial 0", "gates/cy.png")],
        comparison_pictures=[("corridor 0", "random/c0.png")],
        video={"path": "video/run.mp4", "frames": 90, "fps": 6, "caption": "GNM in CY"},
        stages={"data_boxes": 40.0, "safernav": 150.0, "random": 30.0},
    )


def test_the_report_holds_the_numbers_it_is_given_and_names_existing_files(tmp_path):
    path = tmp_path / "report.md"
    given = inputs(tmp_path)
    given["finetune"]["loss"] = {"loss": 0.4321, "loss_action": 0.1234, "loss_safe": 0.0567, "step": 123}
    text = write_demo_report(path, **given)
    assert path.read_text() == text
    rows = {line.split(" | ")[0]: line for line in text.splitlines() if line.startswith("| ")}
    assert (
        rows["| privileged"]
        == "| privileged | 3/3 goals, 0.00 collisions per run | 2/3 goals, 1.33 collisions per run |"
    )
    assert (
        rows["| own topomap"]
        == "| own topomap | 1/3 goals, 0.67 collisions per run | 3/3 goals, 2.00 collisions per run |"
    )
    assert rows["| SAFER-Nav"] == "| SAFER-Nav | 7/11 | 64 | 0.45 |"
    assert rows["| GNM"] == "| GNM | 4/11 | 36 | 1.82 |"
    assert rows["| total"] == "| total | 220 |"
    assert "## 3. The fine-tune beside the backbone on 11 held-out box corridors" in text
    assert (
        "for 123 steps (15744 (context, goal) pairs) on 17 expert runs among training boxes (901 frames)"
        in text
    )
    assert "last logged loss 0.432, loss_action 0.123, loss_safe 0.057." in text
    assert "A demonstration, not a result: 11 corridors and a fine-tune of 123 steps on 17 runs" in text
    assert "(90 frames, 15 s at 6 fps)" in text
    assert "in 3.7 min" in text
    pictures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert pictures == ["gates/te.png", "gates/cy.png", "random/c0.png"]
    assert all((tmp_path / p).is_file() for p in pictures)
    assert re.findall(r"Video: \[[^\]]*\]\(([^)]+)\)", text) == ["video/run.mp4"]


def test_a_missing_picture_or_unequal_corridors_are_refused(tmp_path):
    given = inputs(tmp_path)
    (tmp_path / "random" / "c0.png").unlink()
    with pytest.raises(FileNotFoundError, match=r"the files it names do not exist: \['random/c0.png'\]"):
        write_demo_report(tmp_path / "report.md", **given)
    given = inputs(tmp_path)
    given["comparison"]["GNM"] = aggregate(4, 10, 1.8)
    with pytest.raises(ValueError, match=r"different numbers of corridors \[10, 11\]"):
        write_demo_report(tmp_path / "report.md", **given)
    assert not (tmp_path / "report.md").exists()


def test_the_toy_study_report_has_a_learning_curve_table_only_with_its_rows():
    # `make demo-study` prints the whole report (the old `head -40` cut it after this table's header)
    from lerobot_safernav.sim.evaluation.study_report import gate_lines

    gate = {"goal_rate": 0.5, "successes": 1, "trials": 2, "end_reasons": {"goal_node": 1, "stuck": 1}}
    point = {
        "step": 20,
        "pairs": 640,
        "successes": 1,
        "trials": 2,
        "goal_rate": 0.5,
        "collisions_per_run": 1.5,
    }
    gates = {"g1_privileged": gate, "g2_topomap": gate, "learning_curve": [point]}
    lines, _ = gate_lines(gates, None, baseline=("gnm", "GNM"))
    header = lines.index("| step | pairs | goals | goal rate | collisions/run |")
    assert lines[header + 1 :] == ["|---|---|---|---|---|", "| 20 | 640 | 1/2 | 50 % | 1.50 |"]
    lines, _ = gate_lines({**gates, "learning_curve": []}, None, baseline=("gnm", "GNM"))
    assert not any(line.startswith("| step") or "against the (context, goal) pairs" in line for line in lines)
