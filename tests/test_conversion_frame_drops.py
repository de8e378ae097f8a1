"""The same frame rules for every source: an unreadable frame is dropped alone and splits its episode,
backward and stationary stretches are cut (ViNT folders and LeRobotDatasets into whole forward runs;
raw bags as ViNT's filter_backwards, see ``test_conversion_bags.py``) unless --keep-backward, and
resampling takes the frame nearest to each grid time. Every dropped frame is counted per input.

Placeholder masks (``--segmenter none``) and 85x64 frames (the smallest a policy reads) keep it fast.
"""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from dataset_conversion.convert import RunOptions, SegmenterOptions, format_summary, run_conversion
from dataset_conversion.pipeline import FrameOptions
from dataset_conversion.readback import read_frames
from dataset_conversion.sources import LeRobotDatasetSource, VintTrajectorySource
from lerobot_safernav.testing.synthetic import write_lerobot_source, write_vint_trajectory
from lerobot_safernav.testing.tiny_models import corridor_frames

SPEED, HEADING, START = 0.4, 0.3, np.array([1.0, -2.0])


def drive(times: np.ndarray, backward=(), still=()) -> tuple[np.ndarray, np.ndarray]:
    """Poses of a robot facing HEADING that drives forward at SPEED from START, except that it backs
    up during the ``backward`` (t0, t1] intervals and stands still during the ``still`` ones."""
    times = np.asarray(times, dtype=np.float64)
    velocity = np.full(len(times), SPEED)  # velocity[i]: over the step that ends at frame i
    for t0, t1 in backward:
        velocity[(times > t0) & (times <= t1)] = -SPEED
    for t0, t1 in still:
        velocity[(times > t0) & (times <= t1)] = 0.0
    arc = np.cumsum(velocity * np.diff(times, prepend=times[0]))
    positions = START + arc[:, None] * np.array([math.cos(HEADING), math.sin(HEADING)])
    return positions, np.full(len(times), HEADING)


def convert(source, out, **frame_options) -> dict:
    return run_conversion(
        source,
        RunOptions(
            output=out,
            segmenter=SegmenterOptions(spec="none"),
            val_fraction=0.0,
            frames=FrameOptions(image_size=(85, 64), **frame_options),
        ),
    )


def episodes_of(manifest: dict) -> list[tuple[str, int]]:
    return [(ep["name"], ep["num_frames"]) for rec in manifest["items"] for ep in rec["episodes"]]


# ---- ViNT trajectory folders ------------------------------------------------------------------


def test_vint_unreadable_frame_is_dropped_alone_and_splits_the_trajectory(tmp_path):
    """Item 6: 30 frames with 12.jpg corrupt -> frames 0..11 and 13..29, not nothing."""
    positions, yaws = drive(np.arange(30) / 4)
    folder = write_vint_trajectory(
        tmp_path / "tree", "traj", corridor_frames(30, height=24, width=32, seed=1), positions, yaws
    )
    (folder / "12.jpg").write_bytes(b"\xff\xd8 truncated")
    manifest = convert(VintTrajectorySource(str(tmp_path / "tree")), tmp_path / "out")
    assert episodes_of(manifest) == [("traj_part0", 12), ("traj_part1", 17)]
    assert manifest["items"][0]["frames"] == {"input": 30, "kept": 29, "dropped": {"unreadable_image": 1}}
    frames = read_frames(tmp_path / "out")
    np.testing.assert_allclose(frames["pose"][frames["episode_index"] == 1][:, :2], positions[13:], atol=1e-6)
    assert [(i["file"], i["reason"].split(" (")[0]) for i in manifest["issues"]] == [
        (str(folder / "12.jpg"), "unreadable image")
    ]
    summary = format_summary(manifest)
    assert "items: 1 (1 converted, 0 skipped); episodes: 2 (train 2, val 0); frames: 29" in summary
    assert "  - traj: kept 29 of 30 frames; dropped 1 unreadable image" in summary


def test_vint_backward_and_stationary_stretches_are_cut_unless_kept(tmp_path):
    """Item 7: the filter applies to ViNT folders too; --keep-backward turns it off."""
    positions, yaws = drive(np.arange(40) / 4, backward=[(3.0, 4.0)], still=[(7.0, 8.0)])  # 10 s at 4 Hz
    write_vint_trajectory(
        tmp_path / "tree", "traj", corridor_frames(40, height=24, width=32, seed=2), positions, yaws
    )
    source = VintTrajectorySource(str(tmp_path / "tree"))
    cut = convert(source, tmp_path / "cut")
    # frames 0..12 forward (12 -> 13 is the first step back), 16..28 (28 -> 29 stands still), 32..39 (8: too short)
    assert episodes_of(cut) == [("traj_0", 13), ("traj_1", 13)]
    assert cut["items"][0]["frames"] == {
        "input": 40,
        "kept": 26,
        "dropped": {"backward_or_stationary": 6, "too_short": 8},
    }
    frames = read_frames(tmp_path / "cut")
    steps = np.diff(frames["pose"][frames["episode_index"] == 1][:, :2], axis=0) @ [
        math.cos(HEADING),
        math.sin(HEADING),
    ]
    assert steps.min() > 0.09  # every kept step moves forward
    assert (
        "  - traj: kept 26 of 40 frames; dropped 6 backward/stationary, 8 in pieces too short"
        in format_summary(cut)
    )
    kept = convert(source, tmp_path / "kept", keep_backward=True)
    assert episodes_of(kept) == [("traj", 40)] and kept["items"][0]["frames"]["dropped"] == {}
    assert kept["frames"]["motion_filter"].startswith("off (--keep-backward)")


# ---- an existing LeRobotDataset -----------------------------------------------------------------


def _corrupt_image(root, episode: int, frame_index: int, key: str = "observation.images.image") -> None:
    """Replace one stored PNG of a LeRobotDataset source by garbage bytes."""
    path = root / "data/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    rows = np.flatnonzero(
        (np.asarray(table["episode_index"]) == episode) & (np.asarray(table["frame_index"]) == frame_index)
    )
    cells = table[key].to_pylist()
    cells[int(rows[0])] = {**cells[int(rows[0])], "bytes": b"\x89PNG broken"}
    column = table.schema.get_field_index(key)
    pq.write_table(
        table.set_column(column, table.schema.field(key), pa.array(cells, type=table.schema.field(key).type)),
        path,
    )


@pytest.fixture(scope="module")
def lerobot_10hz(tmp_path_factory):
    """10 Hz: episode 0 drives straight for 10 s with source frame 50 (t = 5 s) corrupt; episode 1
    backs up from 3 to 4 s and stands still from 6.5 to 7.5 s."""
    root = tmp_path_factory.mktemp("ler10") / "src"
    times = np.arange(100) / 10
    poses = [drive(times), drive(times, backward=[(3.0, 4.0)], still=[(6.5, 7.5)])]
    episodes = [
        (corridor_frames(100, height=24, width=32, seed=10 + e), *pose) for e, pose in enumerate(poses)
    ]
    write_lerobot_source(root, episodes, fps=10)
    _corrupt_image(root, episode=0, frame_index=50)
    out = tmp_path_factory.mktemp("ler10_out") / "ds"
    return convert(LeRobotDatasetSource(repo_id="local/x", root=str(root)), out), read_frames(out), episodes


def test_lerobot_unreadable_frame_and_backward_stretch(lerobot_10hz):
    """Items 6 and 7 on the LeRobot source: 40 grid frames per episode (4 Hz, 0..9.75 s)."""
    manifest, _, _ = lerobot_10hz
    # episode 0: grid frame 20 (source frame 50) is unreadable -> 20 + 19 frames
    # episode 1: backwards over grid frames 12..16 (3..4 s), still over 26..30 (6.5..7.5 s): forward runs
    # 0..12, 16..26 and 30..39 (10 frames: too short)
    assert episodes_of(manifest) == [
        ("episode_000000_part0", 20),
        ("episode_000000_part1", 19),
        ("episode_000001_0", 13),
        ("episode_000001_1", 11),
    ]
    tallies = {r["name"]: r["frames"] for r in manifest["items"]}
    assert tallies["episode_000000"] == {"input": 40, "kept": 39, "dropped": {"unreadable_image": 1}}
    assert tallies["episode_000001"] == {
        "input": 40,
        "kept": 24,
        "dropped": {"backward_or_stationary": 6, "too_short": 10},
    }
    unreadable = [i for i in manifest["issues"] if i["reason"].startswith("unreadable image")]
    assert [i["file"].rsplit(" ", 1)[-1] for i in unreadable] == ["50"]  # "... (episode 0) frame 50"


def _kept_source_times(frames: dict, episode: int) -> np.ndarray:
    """Source times of a written episode's frames, read off its poses (the robot moves at SPEED)."""
    positions = frames["pose"][frames["episode_index"] == episode][:, :2]
    return np.linalg.norm(positions - START, axis=1) / SPEED


@pytest.mark.parametrize("fps", [10, 15])
def test_resampling_takes_the_frame_nearest_to_each_grid_time(fps, tmp_path):
    """Item 8: every kept frame is within half a source period of its 0.25 s grid time (the old
    zero-order hold lagged by up to a whole period), so each step is within one source period of
    0.25 s; the manifest records the measured spacing."""
    times = np.arange(6 * fps) / fps
    root = tmp_path / "src"
    write_lerobot_source(
        root, [(corridor_frames(len(times), height=24, width=32, seed=fps), *drive(times))], fps=fps
    )
    manifest = convert(LeRobotDatasetSource(repo_id="local/x", root=str(root)), tmp_path / "out")
    kept = _kept_source_times(read_frames(tmp_path / "out"), 0)
    period = 1.0 / fps
    grid = np.arange(len(kept)) * 0.25
    assert len(kept) == 24  # 0 .. 5.75 s
    assert np.abs(kept - grid).max() <= period / 2 + 1e-5
    steps = np.diff(kept)
    assert np.abs(steps - 0.25).max() <= period + 1e-5
    spacing = manifest["time_spacing"]
    assert spacing["steps"] == 23 and spacing["mean_s"] == pytest.approx((kept[-1] - kept[0]) / 23, abs=1e-5)
    assert spacing["max_abs_deviation_s"] == pytest.approx(np.abs(steps - 0.25).max(), abs=1e-5)
    if fps == 15:  # 3.75 source frames per step: steps of 3 or 4 frames, 0.2 or 0.267 s
        assert sorted(set(np.round(steps * fps).astype(int))) == [3, 4]
