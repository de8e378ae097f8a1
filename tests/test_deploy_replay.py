"""Offline replay writes one annotated PNG per frame, a path plot and a per-frame summary."""

import json

import numpy as np
import pytest
from PIL import Image

from lerobot_safernav import schema
from lerobot_safernav.deploy.commands import Command, NavigatorConfig
from lerobot_safernav.deploy.navigation import Topomap
from lerobot_safernav.deploy.replay import (
    FRAME_FILE,
    read_dataset_episode,
    read_image_folder,
    replay,
    topomap_from_dataset_episode,
)
from lerobot_safernav.deploy.replay_drawing import integrate_commands
from lerobot_safernav.testing.random_policy import random_policy

H, W = 64, 85


@pytest.fixture(scope="module")
def safernav():
    return random_policy("safernav", seed=0, metric_waypoint_spacing=0.05)


def corridor(n, seed=0):
    rng = np.random.default_rng(seed)
    frames, masks = [], []
    for i in range(n):
        img = np.empty((H, W, 3), dtype=np.uint8)
        img[: H // 2] = (180, 180, 200)
        img[H // 2 :] = (90, 70, 60)
        img = np.clip(img + rng.integers(-10, 11, img.shape), 0, 255).astype(np.uint8)
        mask = np.zeros((H, W), dtype=bool)
        mask[H // 2 :] = True
        if i >= 2:
            mask[50:, 10 + 2 * i : 40 + 2 * i] = False  # an obstacle drifting right
            img[50:, 10 + 2 * i : 40 + 2 * i] = (200, 40, 40)
        frames.append(img)
        masks.append(mask)
    return frames, masks


def test_replay_of_an_image_folder_writes_one_png_per_frame(safernav, tmp_path):
    frames, masks = corridor(5)
    folder = tmp_path / "traj"
    folder.mkdir()
    for i, img in enumerate(frames):
        Image.fromarray(img).save(folder / f"{i}.jpg", quality=95)
    recording = read_image_folder(folder)
    assert len(recording.frames) == 5 and recording.poses is None
    recording.masks = masks  # masks supplied by the caller (no segmenter)
    far_goal = Topomap(corridor(20, seed=5)[0])  # radius 1, no "close" advance: the goal stays out of reach
    result = replay(
        safernav,
        recording,
        far_goal,
        tmp_path / "out",
        config=NavigatorConfig(radius=1, close_threshold=-np.inf),
    )
    written = sorted(p.name for p in (tmp_path / "out").glob("frame_*.png"))
    assert written == [FRAME_FILE.format(i) for i in range(5)]
    assert [p.name for p in result.frame_files] == written
    assert result.path_file.name == "path.png" and result.path_file.is_file()
    with Image.open(result.frame_files[0]) as png:
        assert png.size == (800, 360)  # 8 x 3.6 in at 100 dpi
    summary = json.loads(result.summary_file.read_text())
    assert len(summary) == 5 and all(s["stepped"] for s in summary)  # 4 Hz recording: every frame is a step
    assert summary[3]["gamma"] == pytest.approx(0.3)  # the obstacle is detected
    assert [c.gamma for c in result.commands] == pytest.approx([s["gamma"] for s in summary])


def test_replay_of_a_dataset_episode_uses_its_masks_poses_and_timestamps(safernav, tmp_path):
    frames, masks = corridor(6, seed=1)
    dataset = schema.create_dataset(
        "test/replay",
        tmp_path / "ds",
        height=H,
        width=W,
        metric_waypoint_spacing=0.05,
        mask_source=schema.mask_source_record("simulator"),
    )
    positions = np.stack([np.arange(6) * 0.05, np.zeros(6)], axis=1)
    schema.write_episode(dataset, np.stack(frames[:4]), np.stack(masks[:4]), positions[:4], np.zeros(4))
    schema.write_episode(dataset, np.stack(frames), np.stack(masks), positions, np.zeros(6))
    dataset.finalize()

    episode = read_dataset_episode(tmp_path / "ds", 1, repo_id="test/replay")
    assert len(episode.frames) == 6
    assert all(np.array_equal(a, b) for a, b in zip(episode.frames, frames))  # PNG storage is lossless
    assert all(np.array_equal(a, b) for a, b in zip(episode.masks, masks))
    np.testing.assert_allclose(episode.timestamps, np.arange(6) / 4)
    np.testing.assert_allclose(episode.poses[:, 0], positions[:, 0], atol=1e-6)
    with pytest.raises(ValueError, match="episodes 0..1, not 5"):
        read_dataset_episode(tmp_path / "ds", 5, repo_id="test/replay")

    topomap = topomap_from_dataset_episode(tmp_path / "ds", 1, every=4, repo_id="test/replay")
    assert (
        len(topomap) == 3 and np.array_equal(topomap[1], frames[4]) and np.array_equal(topomap[2], frames[5])
    )
    result = replay(safernav, episode, topomap, tmp_path / "out", draw=True)
    assert len(result.commands) == 6 and len(list((tmp_path / "out").glob("frame_*.png"))) == 6
    assert (tmp_path / "out" / "path.png").is_file()


def test_command_line_replays_a_saved_vint_checkpoint(tmp_path, capsys):
    from lerobot_safernav.deploy.replay import main

    random_policy("vint", seed=3).save_pretrained(tmp_path / "ckpt")
    frames, _ = corridor(3, seed=2)
    for i, img in enumerate(frames):
        Image.fromarray(img).save(tmp_path / f"{i}.png")
    main(
        [
            "--policy",
            str(tmp_path / "ckpt"),
            "--frames",
            str(tmp_path),
            "--topomap-every",
            "1",
            "--out",
            str(tmp_path / "out"),
        ]
    )
    assert len(list((tmp_path / "out").glob("frame_*.png"))) == 3
    assert capsys.readouterr().out.splitlines()[-1].startswith(f"3 frames -> {tmp_path / 'out'} (")


def test_integrated_path_follows_unicycle_arcs():
    cmds = [
        Command(0.2, 0.0, False, 0, timestamp=0.0),
        Command(0.2, np.pi / 2, False, 0, timestamp=1.0),
        Command(0.0, 0.0, False, 0, timestamp=2.0),
    ]
    poses = integrate_commands(cmds)
    np.testing.assert_allclose(poses[1], [0.2, 0.0, 0.0], atol=1e-9)
    r = 0.2 / (np.pi / 2)  # a quarter circle to the left
    np.testing.assert_allclose(poses[2], [0.2 + r, r, np.pi / 2], atol=1e-9)
