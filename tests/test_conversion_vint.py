"""ViNT trajectory folders (jpg + traj_data.pkl) -> SAFER-Nav LeRobotDataset, with a tiny OneFormer.

Covers: frame counts, the stored masks against the class-id rule on the model's own semantic maps,
the exact mask round trip, every corrupt input in the summary, resume after an interruption,
parallel workers, shards + merge, ViNT data_splits, and loading through LeRobot.
"""

from __future__ import annotations

import json
import pickle
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from tiny_segmenters import one_torch_thread, tiny_oneformer_dir  # noqa: F401 (fixture)

from dataset_conversion.convert import (
    RunOptions,
    SegmenterOptions,
    SimulatedInterruption,
    format_summary,
    run_conversion,
)
from dataset_conversion.merge import ShardMismatchError, merge_shards
from dataset_conversion.pipeline import FrameOptions
from dataset_conversion.readback import frames_equal, read_frames
from dataset_conversion.sources import VintTrajectorySource, read_rgb_file
from dataset_conversion.staging import Staging, StagingMismatchError
from dataset_conversion.writer import MANIFEST_FILE
from lerobot_safernav import schema
from lerobot_safernav.image_ops import center_crop_to_aspect, resize_mask_nearest, resize_rgb
from lerobot_safernav.segmentation.base import traversable_from_semantic
from lerobot_safernav.segmentation.hf import OneFormerSegmenter
from lerobot_safernav.testing.synthetic import straight_poses, write_vint_data_splits, write_vint_trajectory
from lerobot_safernav.testing.tiny_models import corridor_frames

# what the conversion stores by default (4:3, covering every policy's input)
STORED_HW = schema.DEFAULT_STORED_SIZE
STORED_WH = STORED_HW[::-1]

HEIGHT, WIDTH = 48, 72  # wider than 4:3, so ViNT's centre crop (to 48x64) is exercised
GOOD = {"traj_a": (12, 0.25), "traj_b": (13, 0.30), "traj_c": (12, 0.25)}  # name: (frames, metres per step)
BATCH = 4


def _frames(name: str, num: int) -> list[np.ndarray]:
    return corridor_frames(num, height=HEIGHT, width=WIDTH, seed=sum(map(ord, name)))


def build_tree(root: Path) -> dict[str, str]:
    """Three good trajectories and one of each corrupt kind; returns {corrupt item: file at fault}."""
    for k, (name, (num, step)) in enumerate(GOOD.items()):
        positions, yaws = straight_poses(num, step_m=step, heading=0.2 * k)
        write_vint_trajectory(root, name, _frames(name, num), positions, yaws)
    positions, yaws = straight_poses(8)
    write_vint_trajectory(root, "short_d", _frames("short_d", 8), positions, yaws)
    positions, yaws = straight_poses(12)
    write_vint_trajectory(root, "badjpg_e", _frames("badjpg_e", 12), positions, yaws)
    (root / "badjpg_e/5.jpg").write_bytes(b"\xff\xd8\xff\xe0 truncated")
    write_vint_trajectory(root, "mismatch_f", _frames("mismatch_f", 12), positions, yaws[:11])
    nan_positions = positions.copy()
    nan_positions[4, 1] = np.nan
    write_vint_trajectory(root, "nan_g", _frames("nan_g", 12), nan_positions, yaws)
    write_vint_trajectory(root, "nopkl_h", _frames("nopkl_h", 12), positions, yaws)
    (root / "nopkl_h/traj_data.pkl").unlink()
    return {
        "short_d": str(root / "short_d"),
        "badjpg_e": str(root / "badjpg_e/5.jpg"),
        "mismatch_f": str(root / "mismatch_f/traj_data.pkl"),
        "nan_g": str(root / "nan_g/traj_data.pkl"),
        "nopkl_h": str(root / "nopkl_h/traj_data.pkl"),
    }


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    root = tmp_path_factory.mktemp("vint_tree")
    return root, build_tree(root)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    return tiny_oneformer_dir(tmp_path_factory)


def options(output: Path, model_dir: Path, **overrides) -> RunOptions:
    base = dict(
        output=output,
        segmenter=SegmenterOptions(spec=f"oneformer:{model_dir}", device="cpu", batch_size=BATCH),
        frames=FrameOptions(batch_size=BATCH),
        val_fraction=0.34,
        seed=0,
        metric_waypoint_spacing=0.255,
    )
    base.update(overrides)
    return RunOptions(**base)


@pytest.fixture(scope="module")
def converted(tree, model_dir, tmp_path_factory):
    root, _ = tree
    out = tmp_path_factory.mktemp("vint_out") / "dataset"
    manifest = run_conversion(VintTrajectorySource(str(root)), options(out, model_dir, keep_staging=True))
    return out, manifest, read_frames(out)


def _episodes_in_order(manifest: dict) -> list[str]:
    return [ep["name"] for rec in manifest["items"] for ep in rec["episodes"]]


def test_frame_counts_split_and_order(converted):
    out, manifest, frames = converted
    info = json.loads((out / "meta/info.json").read_text())
    splits = json.loads((out / "meta/splits.json").read_text())
    order = _episodes_in_order(manifest)
    assert sorted(order) == sorted(GOOD)
    assert info["total_episodes"] == 3 and info["total_frames"] == sum(n for n, _ in GOOD.values()) == 37
    assert info["fps"] == schema.DEFAULT_FPS == 4
    # one validation item of three; train episodes first, each split by name
    assert info["splits"] == {"train": "0:2", "val": "2:3"}
    assert splits["train"] == [0, 1] and splits["val"] == [2]
    assert order[:2] == sorted(order[:2])
    lengths = [int((frames["episode_index"] == e).sum()) for e in range(3)]
    assert lengths == [GOOD[name][0] for name in order]
    assert info["features"][schema.IMAGE_KEY]["shape"] == [*STORED_HW, 3]
    assert info["features"][schema.POSE_KEY]["info"]["metric_waypoint_spacing"] == 0.255


def test_rgb_poses_and_actions_match_the_source(converted, tree):
    root, _ = tree
    _, manifest, frames = converted
    for e, name in enumerate(_episodes_in_order(manifest)):
        rows = frames["episode_index"] == e
        with (root / name / "traj_data.pkl").open("rb") as fh:
            traj = pickle.load(fh)
        expected_rgb = np.stack(
            [
                resize_rgb(center_crop_to_aspect(read_rgb_file(root / name / f"{i}.jpg")), STORED_WH)
                for i in range(GOOD[name][0])
            ]
        )
        np.testing.assert_array_equal(frames["rgb"][rows], expected_rgb)
        np.testing.assert_allclose(frames["pose"][rows][:, :2], traj["position"], atol=1e-6)
        np.testing.assert_allclose(frames["pose"][rows][:, 2], traj["yaw"], atol=1e-6)
        expected_actions = schema.future_waypoints(traj["position"], traj["yaw"]).reshape(rows.sum(), -1)
        np.testing.assert_allclose(frames["action"][rows], expected_actions, atol=1e-6)


def test_each_mask_is_the_class_rule_on_the_models_semantic_map(converted, tree, model_dir):
    root, _ = tree
    _, manifest, frames = converted
    segmenter = OneFormerSegmenter(str(model_dir), device="cpu", batch_size=BATCH)
    for e, name in enumerate(_episodes_in_order(manifest)):
        cropped = [
            center_crop_to_aspect(read_rgb_file(root / name / f"{i}.jpg")) for i in range(GOOD[name][0])
        ]
        # same batches as the conversion (BATCH frames), so the model sees identical inputs
        semantic = [
            m for s in range(0, len(cropped), BATCH) for m in segmenter.semantic_maps(cropped[s : s + BATCH])
        ]
        expected = np.stack(
            [resize_mask_nearest(traversable_from_semantic(m, (3, 13, 29)), STORED_WH) for m in semantic]
        )
        np.testing.assert_array_equal(frames["traversable"][frames["episode_index"] == e], expected)
    assert 0.0 < frames["traversable"].mean() < 1.0  # the check above is not trivially all-false/all-true


def test_mask_round_trip_is_bit_exact(converted, tree):
    out, manifest, frames = converted
    staging = Staging(out.with_name(out.name + ".staging"))
    staged = []
    for rec in manifest["items"]:
        staged += [staging.load_episode(rec, j).traversable for j in range(len(rec["episodes"]))]
    staged = np.concatenate(staged)
    np.testing.assert_array_equal(frames["traversable"], staged)
    assert set(np.unique(frames["mask_image"])) <= {0, 255}
    assert (frames["mask_image"] == frames["mask_image"][..., :1]).all()  # 3 equal channels
    bytes_per_frame = manifest["bytes_per_frame"]
    assert 0 < bytes_per_frame[schema.MASK_KEY] < 1000 < bytes_per_frame[schema.IMAGE_KEY]


def test_every_corrupt_input_is_in_the_summary(converted, tree):
    _, expected = tree
    _, manifest, _ = converted
    by_item = {
        i["item"]: i
        for i in manifest["issues"]
        if not i["reason"].startswith("too short") or i["item"] == "short_d"
    }
    assert set(by_item) == set(expected)
    for item, file in expected.items():
        assert by_item[item]["file"] == file
    assert "too short: 8 frames, a training sample needs 11" in by_item["short_d"]["reason"]
    assert "unreadable image" in by_item["badjpg_e"]["reason"]
    # 5.jpg alone is dropped; frames 0..4 and 6..11 are too short to train on, and listed as such
    pieces = [
        i["file"]
        for i in manifest["issues"]
        if i["item"] == "badjpg_e" and i["reason"].startswith("too short")
    ]
    assert pieces == [
        f"{tree[0] / 'badjpg_e'} (episode badjpg_e_part0: frames 0..4)",
        f"{tree[0] / 'badjpg_e'} (episode badjpg_e_part1: frames 6..11)",
    ]
    tallies = {r["name"]: r["frames"] for r in manifest["items"]}
    assert tallies["badjpg_e"] == {
        "input": 12,
        "kept": 0,
        "dropped": {"unreadable_image": 1, "too_short": 11},
    }
    assert tallies["traj_b"] == {"input": 13, "kept": 13, "dropped": {}}
    assert by_item["mismatch_f"]["reason"] == "mismatched lengths: position has 12 rows, yaw has 11"
    assert by_item["nan_g"]["reason"].startswith("non-finite pose at frame 4")
    assert by_item["nopkl_h"]["reason"] == "missing"
    skipped = {r["name"] for r in manifest["items"] if r["status"] == "skipped"}
    assert skipped == set(expected)
    summary = format_summary(manifest)
    assert "items: 8 (3 converted, 5 skipped)" in summary
    for file in expected.values():
        assert file in summary


def test_video_storage_converts_to_the_same_frames(converted, tree, model_dir, tmp_path):
    root, _ = tree
    reference = converted[2]
    out = tmp_path / "video"
    run_conversion(VintTrajectorySource(str(root)), options(out, model_dir, storage="video"))
    frames = read_frames(out)
    info = json.loads((out / "meta/info.json").read_text())
    assert {info["features"][k]["dtype"] for k in (schema.IMAGE_KEY, schema.MASK_KEY)} == {"video"}
    assert set(frames_equal(frames, reference)) <= {"mask_image", "rgb"}  # poses, labels, order: equal
    np.testing.assert_array_equal(frames["traversable"], reference["traversable"])
    assert np.abs(frames["rgb"].astype(int) - reference["rgb"].astype(int)).max() <= 2


def test_interrupted_then_resumed_run_equals_uninterrupted(converted, tree, model_dir, tmp_path):
    root, _ = tree
    reference_out, reference_manifest, reference = converted
    out = tmp_path / "dataset"
    source = VintTrajectorySource(str(root))
    with pytest.raises(SimulatedInterruption):
        run_conversion(source, options(out, model_dir, interrupt_after_items=3))
    assert not out.exists()
    staged = {p: p.stat().st_mtime_ns for p in (tmp_path / "dataset.staging/items").glob("*.json")}
    assert len(staged) == 3
    manifest = run_conversion(source, options(out, model_dir, keep_staging=True))
    assert frames_equal(read_frames(out), reference) == []
    assert _episodes_in_order(manifest) == _episodes_in_order(reference_manifest)
    assert json.loads((out / "meta/info.json").read_text())["splits"] == {"train": "0:2", "val": "2:3"}
    # the items staged by the first attempt were reused, not converted again
    assert {p: p.stat().st_mtime_ns for p in staged} == staged
    assert len(list((tmp_path / "dataset.staging/items").glob("*.json"))) == 8


def test_run_interrupted_while_writing_the_dataset_resumes_from_staging(
    converted, tree, model_dir, tmp_path, monkeypatch
):
    import dataset_conversion.writer as writer

    root, _ = tree
    _, _, reference = converted
    out = tmp_path / "dataset"
    source = VintTrajectorySource(str(root))
    real_write = writer.schema.write_episode
    calls = []

    def crash_on_second_episode(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt("simulated Ctrl-C while writing")
        return real_write(*args, **kwargs)

    monkeypatch.setattr(writer.schema, "write_episode", crash_on_second_episode)
    with pytest.raises(KeyboardInterrupt):
        run_conversion(source, options(out, model_dir))
    assert not out.exists() and (tmp_path / ".dataset.incomplete").exists()
    monkeypatch.setattr(writer.schema, "write_episode", real_write)
    run_conversion(source, options(out, model_dir))
    assert frames_equal(read_frames(out), reference) == []
    assert not (tmp_path / ".dataset.incomplete").exists()


def test_resume_with_other_options_is_refused(converted, tree, model_dir, tmp_path):
    root, _ = tree
    source = VintTrajectorySource(str(root))
    with pytest.raises(SimulatedInterruption):
        run_conversion(source, options(tmp_path / "ds", model_dir, interrupt_after_items=1))
    changed = options(tmp_path / "ds", model_dir)
    changed.segmenter.class_ids = (3,)
    with pytest.raises(StagingMismatchError, match=r"segmenter\.class_ids: staged \[3, 13, 29\], now \[3\]"):
        run_conversion(source, changed)


def _write_mask_folder(folder: Path, root: Path) -> None:
    """Precomputed source-size masks (48x72) for the good trajectories: the lower half minus a box."""
    for name, (num, _) in GOOD.items():
        (folder / name).mkdir(parents=True, exist_ok=True)
        for i in range(num):
            mask = np.zeros((HEIGHT, WIDTH), np.uint8)
            mask[HEIGHT // 2 :, :] = 255
            mask[30:40, 5 + 3 * i : 20 + 3 * i] = 0
            Image.fromarray(mask).save(folder / name / f"{i}.png")


@pytest.fixture(scope="module")
def mask_folder(tree, tmp_path_factory):
    root, _ = tree
    folder = tmp_path_factory.mktemp("precomputed_masks")
    _write_mask_folder(folder, root)
    return folder


@pytest.mark.slow  # four conversions, two of them with worker processes
def test_parallel_workers_and_merged_shards_equal_a_single_run(tree, mask_folder, tmp_path):
    """Serial, 2 worker processes, and shards 0/2 + 1/2 merged with LeRobot's aggregation: one dataset."""
    root, _ = tree
    source = VintTrajectorySource(str(root))
    spec = SegmenterOptions(spec=f"masks:{mask_folder}", batch_size=BATCH)

    # spacing "auto": the two shards measure different spacings (traj_b moves 0.30 m/step)
    def run(out, **kw):
        return run_conversion(
            source, options(tmp_path / out, None, segmenter=spec, metric_waypoint_spacing=None, **kw)
        )

    single = run("single")
    reference = read_frames(tmp_path / "single")
    for e, name in enumerate(_episodes_in_order(single)):  # precomputed source-size masks, cropped + resized
        stored = [np.asarray(Image.open(mask_folder / name / f"{i}.png")) != 0 for i in range(GOOD[name][0])]
        expected = np.stack([resize_mask_nearest(center_crop_to_aspect(m), STORED_WH) for m in stored])
        np.testing.assert_array_equal(reference["traversable"][reference["episode_index"] == e], expected)
    assert single["segmenter"]["backend"] == "precomputed_png"

    parallel = run("parallel", num_workers=2)
    assert frames_equal(read_frames(tmp_path / "parallel"), reference) == []
    assert _episodes_in_order(parallel) == _episodes_in_order(single)

    shard_dirs = [tmp_path / "shard0", tmp_path / "shard1"]
    for i, shard_dir in enumerate(shard_dirs):
        run(shard_dir.name, shard=(i, 2), staging_dir=tmp_path / "single.staging")  # staging can be shared
    spacings = [
        json.loads((d / MANIFEST_FILE).read_text())["metric_waypoint_spacing"]["value"] for d in shard_dirs
    ]
    assert spacings[0] != spacings[1]
    merged = merge_shards(list(reversed(shard_dirs)), tmp_path / "merged")  # argument order does not matter
    assert frames_equal(read_frames(tmp_path / "merged"), reference) == []
    assert _episodes_in_order(merged) == _episodes_in_order(single)
    info = json.loads((tmp_path / "merged/meta/info.json").read_text())
    single_info = json.loads((tmp_path / "single/meta/info.json").read_text())
    assert info["splits"] == single_info["splits"] == {"train": "0:2", "val": "2:3"}
    assert info["features"][schema.POSE_KEY]["info"]["metric_waypoint_spacing"] == pytest.approx(
        single_info["features"][schema.POSE_KEY]["info"]["metric_waypoint_spacing"], rel=1e-12
    )
    assert merged["totals"]["frames"] == single["totals"]["frames"] == 37
    assert {i["file"] for i in merged["issues"]} == {i["file"] for i in single["issues"]}
    shard0_info = json.loads((shard_dirs[0] / "meta/info.json").read_text())
    assert (
        shard0_info["features"][schema.POSE_KEY]["info"]["metric_waypoint_spacing"] == spacings[0]
    )  # untouched
    with pytest.raises(ShardMismatchError, match=r"shards \[1\] of 2 are missing"):
        merge_shards([shard_dirs[0]], tmp_path / "incomplete")
    with pytest.raises(ShardMismatchError, match="given twice"):
        merge_shards([shard_dirs[0], shard_dirs[0]], tmp_path / "twice")


def test_a_missing_precomputed_mask_skips_its_episode_and_is_listed(tree, mask_folder, tmp_path):
    root, _ = tree
    partial = tmp_path / "masks"
    for path in mask_folder.rglob("*.png"):
        target = partial / path.relative_to(mask_folder)
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(path.read_bytes())
    (partial / "traj_c/7.png").unlink()
    manifest = run_conversion(
        VintTrajectorySource(str(root)),
        options(tmp_path / "ds", None, segmenter=SegmenterOptions(spec=f"masks:{partial}")),
    )
    assert sorted(_episodes_in_order(manifest)) == ["traj_a", "traj_b"]
    issue = next(i for i in manifest["issues"] if i["item"] == "traj_c")
    assert issue["file"] == str(root / "traj_c")
    assert f"{partial / 'traj_c/7.png'}: precomputed mask for frame 'traj_c/7' not found" in issue["reason"]


def test_vint_data_splits_are_honoured(tree, tmp_path):
    root, _ = tree
    split_dir = write_vint_data_splits(
        tmp_path / "data_splits/sacson", train=["traj_c", "traj_a"], test=["traj_b", "gone"]
    )
    source = VintTrajectorySource(str(root), data_splits=str(split_dir))
    manifest = run_conversion(source, options(tmp_path / "ds", None, segmenter=SegmenterOptions(spec="none")))
    assert _episodes_in_order(manifest) == ["traj_a", "traj_c", "traj_b"]
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    assert info["splits"] == {"train": "0:2", "val": "2:3"}
    reasons = {i["item"]: i["reason"] for i in manifest["issues"]}
    assert reasons["gone"] == "listed in data_splits but no such trajectory folder exists"
    assert reasons["short_d"].startswith("not listed in data_splits")
    assert manifest["split"]["method"] == "vint data_splits"


def _mini_tree(root: Path, dest: Path, names: list[str]) -> Path:
    """A copy of some trajectories of the test tree, for short conversions."""
    for name in names:
        (dest / name).mkdir(parents=True)
        for path in (root / name).iterdir():
            (dest / name / path.name).write_bytes(path.read_bytes())
    return dest


def test_info_json_records_where_the_masks_come_from(converted, tree, model_dir, mask_folder, tmp_path):
    """Item 4: meta/info.json (and the manifest) record the mask source; placeholders say so."""
    out, manifest, _ = converted
    record = schema.mask_source_of(json.loads((out / "meta/info.json").read_text())["features"])
    assert record == {
        "backend": "oneformer",
        "placeholder": False,
        "model_id": model_dir.name,
        "revision": manifest["segmenter"]["revision"],
        "class_ids": [3, 13, 29],
        "label_space": "ADE20K-150 (0-indexed)",
    }
    assert record["revision"].startswith("sha256:") and manifest["mask_source"] == record
    mini = _mini_tree(tree[0], tmp_path / "mini", ["traj_a"])
    recorded = {}
    for spec in (f"masks:{mask_folder}", "none"):
        name = spec.partition(":")[0]
        manifest = run_conversion(
            VintTrajectorySource(str(mini)),
            options(tmp_path / name, None, val_fraction=0.0, segmenter=SegmenterOptions(spec=spec)),
        )
        recorded[name] = schema.mask_source_of(
            json.loads((tmp_path / name / "meta/info.json").read_text())["features"]
        )
        assert manifest["mask_source"] == recorded[name]
    assert recorded["masks"] == {
        "backend": "masks",
        "placeholder": False,
        "model_id": mask_folder.name,
        "revision": None,
        "class_ids": None,
        "label_space": "binary PNG, nonzero = traversable",
    }
    assert recorded["none"] == {
        "backend": "none",
        "placeholder": True,
        "model_id": None,
        "revision": None,
        "class_ids": None,
        "label_space": "placeholder: every pixel non-traversable",
    }
    info_none = json.loads((tmp_path / "none/meta/info.json").read_text())
    with pytest.raises(schema.SchemaError, match="its masks are placeholders"):
        schema.require_real_masks(info_none["features"], "none")
    assert "PLACEHOLDER masks" in (tmp_path / "none/README.md").read_text()


def test_staging_is_removed_after_success_unless_kept(tree, tmp_path):
    """Item 13: no OUTPUT.staging is left beside a finished dataset, unless --keep-staging; an explicit
    --staging-dir (which shards may share) is kept."""
    mini = _mini_tree(tree[0], tmp_path / "mini", ["traj_a"])
    source = VintTrajectorySource(str(mini))
    none = SegmenterOptions(spec="none")
    run_conversion(source, options(tmp_path / "plain", None, segmenter=none, val_fraction=0.0))
    assert (tmp_path / "plain/meta/info.json").is_file() and not (tmp_path / "plain.staging").exists()
    run_conversion(
        source, options(tmp_path / "kept", None, segmenter=none, val_fraction=0.0, keep_staging=True)
    )
    assert len(list((tmp_path / "kept.staging/items").glob("*.json"))) == 1
    run_conversion(
        source,
        options(tmp_path / "shared", None, segmenter=none, val_fraction=0.0, staging_dir=tmp_path / "mine"),
    )
    assert (tmp_path / "mine/run_config.json").is_file() and not (tmp_path / "shared.staging").exists()


def test_summary_states_the_realized_validation_share(tree, tmp_path):
    """Item 13: --val-fraction 0.1 on 3 trajectories puts 1 of 3 (33 %) in validation; the summary says so."""
    mini = _mini_tree(tree[0], tmp_path / "mini", list(GOOD))
    manifest = run_conversion(
        VintTrajectorySource(str(mini)),
        options(tmp_path / "ds", None, segmenter=SegmenterOptions(spec="none"), val_fraction=0.1),
    )
    assert manifest["split"]["val_items"] == 1 and manifest["split"][
        "realized_val_fraction"
    ] == pytest.approx(1 / 3)
    assert manifest["totals"]["val_episodes"] == 1
    assert (
        "validation split: 1 of 3 items (33%; seeded sha256 rank, --val-fraction 0.1; 3 items cannot give 10%: "
        "one validation item needs at least 10)"
    ) in format_summary(manifest)


def test_dataset_loads_in_lerobot_with_history_window_and_exact_masks(converted):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out, _, frames = converted
    window = [i / schema.DEFAULT_FPS for i in range(-5, 1)]
    ds = LeRobotDataset(
        "local/x", root=out, delta_timestamps={schema.IMAGE_KEY: window, schema.MASK_KEY: window}
    )
    assert len(ds) == 37 and ds.num_episodes == 3
    item = ds[20]
    assert tuple(item[schema.MASK_KEY].shape) == (6, 3, *STORED_HW)
    for k, t in enumerate(range(15, 21)):
        episode_start = int(np.flatnonzero(frames["episode_index"] == frames["episode_index"][20])[0])
        row = max(t, episode_start)  # LeRobot clamps the window to the episode's first frame
        np.testing.assert_array_equal(
            schema.image_to_mask(item[schema.MASK_KEY][k].numpy()), frames["traversable"][row]
        )
    schema.validate_dataset_features(ds.meta.features, str(out))


def test_dataset_goes_through_lerobot_dataset_viz(converted, monkeypatch):
    """lerobot-dataset-viz's own code path, with a recording stand-in for rerun-sdk (not installed)."""
    from lerobot.scripts import lerobot_dataset_viz
    from lerobot.utils import import_utils

    out, _, frames = converted
    logged = []
    fake = types.ModuleType("rerun")
    fake.init = lambda *a, **k: None
    fake.set_time = lambda *a, **k: None
    fake.Image = lambda img: ("image", np.asarray(img).shape)
    fake.Scalars = lambda values: ("scalars", np.asarray(values).shape)
    fake.log = lambda key, entity=None, **k: logged.append((key, entity))
    blueprint = types.ModuleType("rerun.blueprint")
    fake.blueprint = blueprint
    for name in (
        "Spatial2DView",
        "TimeSeriesView",
        "Grid",
        "Blueprint",
        "Horizontal",
        "Vertical",
        "SeriesLines",
    ):
        setattr(blueprint, name, lambda *a, **k: None)
    monkeypatch.setitem(sys.modules, "rerun", fake)
    monkeypatch.setitem(sys.modules, "rerun.blueprint", blueprint)
    monkeypatch.setitem(import_utils._require_package_cache, "rerun", True)
    monkeypatch.setattr(lerobot_dataset_viz, "build_blueprint_from_dataset", lambda ds: None)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/x", root=out, episodes=[1])
    lerobot_dataset_viz.visualize_dataset(ds, episode_index=1, batch_size=8, num_workers=0)
    frames_in_episode = int((frames["episode_index"] == 1).sum())
    masks = [e for k, e in logged if k == schema.MASK_KEY]
    images = [e for k, e in logged if k == schema.IMAGE_KEY]
    assert len(masks) == len(images) == frames_in_episode
    assert masks[0] == ("image", (*STORED_HW, 3))
    assert [e for k, e in logged if k == schema.ACTION_KEY][0] == ("scalars", (20,))


def test_cli_runs_offline_end_to_end(tree, model_dir, tmp_path, monkeypatch, capsys):
    """``safernav-convert vint`` in-process with every socket connection refused: the OneFormer
    path (weights, image processor, task tokens) needs nothing from the network."""
    import socket
    from importlib.metadata import entry_points

    from dataset_conversion import cli

    root, _ = tree
    mini = tmp_path / "mini_tree"
    for name in ("traj_a", "nan_g"):  # one good and one corrupt trajectory keep it short
        (mini / name).mkdir(parents=True)
        for path in (root / name).iterdir():
            (mini / name / path.name).write_bytes(path.read_bytes())

    def refuse(*args, **kwargs):
        raise OSError(f"network access attempted: {args}")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    out = tmp_path / "cli_out"
    rc = cli.main(
        [
            "vint",
            str(mini),
            "--output",
            str(out),
            "--segmenter",
            f"oneformer:{model_dir}",
            "--device",
            "cpu",
            "--image-size",
            "native",
            "--val-fraction",
            "0",
            "--torch-threads",
            "1",
        ]
    )
    stdout = capsys.readouterr().out
    assert rc == 0
    assert "items: 2 (1 converted, 1 skipped); episodes: 1 (train 1, val 0); frames: 12" in stdout
    assert f"{mini / 'nan_g/traj_data.pkl'}: non-finite pose at frame 4" in stdout
    info = json.loads((out / "meta/info.json").read_text())
    assert info["features"][schema.IMAGE_KEY]["shape"] == [48, 64, 3]  # native = the 4:3 crop of 48x72
    card = (out / "README.md").read_text()
    for text in (str(model_dir), "sha256:", "[3, 13, 29]", "4 Hz", "0.2550 m/step"):
        assert text in card
    scripts = {e.name: e.value for e in entry_points(group="console_scripts")}
    assert (
        scripts["safernav-convert"] == "lerobot_safernav_cli:convert"
    )  # dataset_conversion.cli's main, deferred


def test_a_distilled_segmenter_makes_the_masks_and_is_recorded(tree, tmp_path):
    """--segmenter distilled:DIR: each mask is the distilled network's on the 4:3-cropped source frame,
    resized as every segmenter's; the dataset records the backend and the teacher it came from."""
    import torch

    from lerobot_safernav.segmentation.floor_segmenter import DistilledSegmenter, FloorSegmenterNet

    root, _ = tree
    torch.manual_seed(3)
    FloorSegmenterNet(64, 85, teacher={"backend": "oneformer", "model_id": "tiny"}).save_pretrained(
        tmp_path / "seg"
    )
    spec = SegmenterOptions(spec=f"distilled:{tmp_path / 'seg'}", device="cpu", batch_size=BATCH)
    manifest = run_conversion(VintTrajectorySource(str(root)), options(tmp_path / "ds", None, segmenter=spec))
    frames = read_frames(tmp_path / "ds")
    segmenter = DistilledSegmenter(str(tmp_path / "seg"), device="cpu")
    for e, name in enumerate(_episodes_in_order(manifest)):
        cropped = [
            center_crop_to_aspect(read_rgb_file(root / name / f"{i}.jpg")) for i in range(GOOD[name][0])
        ]
        expected = np.stack([resize_mask_nearest(m, STORED_WH) for m in segmenter.traversable_masks(cropped)])
        np.testing.assert_array_equal(frames["traversable"][frames["episode_index"] == e], expected)
    record = schema.mask_source_of(json.loads((tmp_path / "ds" / "meta/info.json").read_text())["features"])
    assert record["backend"] == "distilled" and not record["placeholder"]
    assert record["teacher"] == {"backend": "oneformer", "model_id": "tiny"}
