"""safernav-distill-segmenter: split, metrics, training on a simulated dataset, the saved folder, loading."""

import json

import numpy as np
import pytest
import torch

from lerobot_safernav.safety.safe_target import SafeTargetParams, analyze_obstacles
from lerobot_safernav.segmentation.distillation import (
    DistillConfig,
    context_windows,
    held_out_episodes,
    held_out_report,
    load_pairs,
    mask_iou,
    obstacle_analysis_agreement,
    predict_masks,
    train_floor_segmenter,
    write_folder,
)
from lerobot_safernav.segmentation.floor_segmenter import DistilledSegmenter, FloorSegmenterNet


def test_held_out_episodes_follow_the_recorded_split_else_lerobots_rule():
    assert held_out_episodes({"splits": {"train": "0:7", "val": "7:9"}}, list(range(9)), 0.5) == [7, 8]
    # no recorded val split: the last ceil(n * fraction) episodes, as --dataset.eval_split holds out
    assert held_out_episodes({"splits": {"train": "0:9"}}, list(range(9)), 0.1) == [8]
    assert held_out_episodes({}, list(range(9)), 0.25) == [6, 7, 8]
    with pytest.raises(ValueError, match="val_fraction"):
        held_out_episodes({}, [0, 1], 0.0)


def test_context_windows_stay_in_their_episode_and_repeat_its_first_frame():
    masks = np.arange(7)[:, None, None] * np.ones((1, 2, 2), dtype=int)  # frame i is all i
    episodes = np.array([0, 0, 0, 1, 1, 1, 1])
    windows = context_windows(masks, episodes, 3)
    assert windows.shape == (7, 3, 2, 2)
    assert windows[:, :, 0, 0].tolist() == [
        [0, 0, 0],
        [0, 0, 1],
        [0, 1, 2],
        [3, 3, 3],  # episode 1 starts: no frame of episode 0 leaks in
        [3, 3, 4],
        [3, 4, 5],
        [4, 5, 6],
    ]


def test_mask_iou_and_agreement_by_hand():
    a = torch.zeros(1, 4, 4, dtype=torch.bool)
    b = torch.zeros(1, 4, 4, dtype=torch.bool)
    a[0, :2] = True  # 8 pixels
    b[0, 1:3] = True  # 8 pixels, 4 shared
    assert mask_iou(a, b) == pytest.approx(4 / 12)
    assert mask_iou(torch.zeros(2, 2, 2), torch.zeros(2, 2, 2)) == 1.0

    from lerobot_safernav.policies.safernav.configuration_safernav import SaferNavConfig

    config = SaferNavConfig()
    params = SafeTargetParams.from_config(config)
    floor = torch.ones(3, 6, 64, 85)
    blocked = floor.clone()
    blocked[:, :, 40:, 20:60] = 0  # an obstacle ahead in every frame
    same = obstacle_analysis_agreement(blocked, blocked, params, config.blend_eta, config.blend_gamma_max)
    assert same["rho_mae"] == 0 and same["gamma_now_mae"] == 0 and same["detection_agreement"] == 1
    miss = obstacle_analysis_agreement(floor, blocked, params, config.blend_eta, config.blend_gamma_max)
    teacher = analyze_obstacles(blocked, params)
    assert miss["rho_mae"] == pytest.approx(float(teacher.rho.mean()), rel=1e-6)  # student's rho is 0
    assert miss["detection_agreement"] == float((~teacher.detected).float().mean())
    assert miss["detected_rate_student"] == 0.0


@pytest.fixture(scope="module")
def pairs(sim_dataset):
    return load_pairs(sim_dataset)


@pytest.fixture(scope="module")
def distilled(pairs):
    """A toy distillation: 3 episodes, the last held out, 12 steps at the stored 64x85."""
    val = np.flatnonzero(pairs["episode_index"] == pairs["episode_index"].max())
    train = np.flatnonzero(pairs["episode_index"] != pairs["episode_index"].max())
    config = DistillConfig(steps=12, batch_size=8, eval_every=6, lr=3e-3)
    model, history = train_floor_segmenter(pairs, train, val, config, progress=False)
    return model, history, train, val, config


def test_distillation_loss_falls_and_the_report_is_recomputable(pairs, distilled):
    model, history, _, val, config = distilled
    assert pairs["teacher"]["backend"] == "simulator"  # the sim's masks are exact: the teacher
    first, last = (
        np.mean([h["train_loss"] for h in history[:3]]),
        np.mean([h["train_loss"] for h in history[-3:]]),
    )
    assert last < 0.8 * first
    assert [h["step"] for h in history if "val_iou" in h] == [6, 12]
    report = held_out_report(model, pairs, val, config)
    student = predict_masks(model, pairs["rgb"][val])
    teacher = torch.from_numpy(pairs["masks"][val])
    assert report["frames"] == len(val)
    assert report["iou"] == pytest.approx(mask_iou(student, teacher))
    assert report["pixel_accuracy"] == pytest.approx(float((student == teacher).float().mean()))
    assert 0.0 <= report["detection_agreement"] <= 1.0 and report["rho_mae"] >= 0.0


def test_saved_folder_reloads_to_identical_outputs_and_serves_as_a_segmenter(tmp_path, pairs, distilled):
    from lerobot_safernav.segmentation.segmenters import make_segmenter, mask_source_of_provenance

    model, history, _, val, config = distilled
    report = {
        "dataset": "sim",
        "teacher": pairs["teacher"],
        "input_size": list(model.input_size),
        "val_episodes": [2],
        "config": {"steps": config.steps, "batch_size": config.batch_size},
        "train_seconds": 1.0,
        "held_out": held_out_report(model, pairs, val, config),
        "history": history,
    }
    write_folder(model, report, tmp_path / "seg")
    assert sorted(p.name for p in (tmp_path / "seg").iterdir()) == [
        "README.md",
        "config.json",
        "distillation.json",
        "model.safetensors",
    ]
    assert json.loads((tmp_path / "seg" / "config.json").read_text())["teacher"]["backend"] == "simulator"
    card = (tmp_path / "seg" / "README.md").read_text()
    assert f"| IoU (traversable) | {report['held_out']['iou']:.3f} |" in card and "backend=simulator" in card

    reloaded = FloorSegmenterNet.from_pretrained(str(tmp_path / "seg")).eval()
    x = torch.rand(2, 3, 120, 160)  # a camera-size frame: resized in, logits resized out
    with torch.inference_mode():
        assert torch.equal(model.eval()(x), reloaded(x))

    segmenter = make_segmenter(f"distilled:{tmp_path / 'seg'}")
    frames = list(pairs["rgb"][val[:3]])
    masks = segmenter.traversable_masks(frames)
    with torch.inference_mode():
        expected = model(torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).float() / 255)[:, 0] > 0
    assert all(np.array_equal(m, e) for m, e in zip(masks, expected.numpy()))
    record = mask_source_of_provenance(segmenter.provenance())
    assert record["backend"] == "distilled" and record["teacher"]["backend"] == "simulator"


def test_cli_trains_writes_curves_and_refuses_bad_input(tmp_path, sim_dataset, capsys):
    from PIL import Image

    from lerobot_safernav.segmentation.distill_command import main

    out = tmp_path / "seg"
    main(["--dataset", str(sim_dataset), "--out", str(out), "--steps", "4", "--eval-every", "2"])
    printed = capsys.readouterr().out
    report = json.loads((out / "distillation.json").read_text())
    assert f"held-out IoU {report['held_out']['iou']:.3f}" in printed
    assert report["val_episodes"] == [2] and report["config"]["steps"] == 4  # 3 episodes: ceil(0.3) = 1
    for png in ("curves.png", "examples.png"):
        image = np.asarray(Image.open(out / png).convert("L"))
        assert image.std() > 10

    with pytest.raises(SystemExit):
        main(["--dataset", str(sim_dataset), "--out", str(out), "--steps", "1"])
    assert "exists; pass --overwrite" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--dataset", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x")])
    assert "is not a LeRobotDataset (no meta/info.json)" in capsys.readouterr().err


def test_a_folder_that_is_not_a_segmenter_is_one_clear_error(tmp_path):
    from lerobot_safernav.segmentation.base import ModelNotAvailableError
    from lerobot_safernav.segmentation.segmenters import make_segmenter

    with pytest.raises(ModelNotAvailableError, match="no model.safetensors"):
        make_segmenter(f"distilled:{tmp_path}")
    with pytest.raises(ModelNotAvailableError, match="not in the local Hugging Face cache"):
        DistilledSegmenter("someone/floor-seg-that-is-not-cached")
    with pytest.raises(ValueError, match="needs a folder or Hub id"):
        make_segmenter("distilled:")


def test_frames_stored_larger_train_a_network_at_the_policy_input(sim_dataset_96):
    """The default input is the policy's 64x85 (where SAFER-Nav reads masks); 128x96 frames are resized
    in and the logits back out, so the loss and the masks are at the stored size."""
    pairs = load_pairs(sim_dataset_96)
    assert pairs["rgb"].shape[1:3] == (96, 128)
    rows = np.arange(len(pairs["rgb"]))
    model, history = train_floor_segmenter(
        pairs, rows, rows[:8], DistillConfig(steps=2, batch_size=4, eval_every=2)
    )
    assert model.input_size == (64, 85) and len(history) == 2 and "val_iou" in history[-1]
    assert tuple(predict_masks(model, pairs["rgb"][:3]).shape) == (3, 96, 128)
