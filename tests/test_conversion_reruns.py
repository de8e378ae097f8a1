"""A failed conversion does not poison the next one, its error says what to fix, and two runs of the
same inputs write the same manifest and a dataset card with the real counts (issue 22, items 5-8).

Raw ROS 1 bags of ``test_conversion_bags`` (10 s: forward, backwards, forward; 39 samples at 4 Hz),
placeholder masks and 85x64 frames keep every conversion to a few seconds.
"""

from __future__ import annotations

import json

import pytest
from test_conversion_bags import write_bag

import dataset_conversion.convert as convert
from dataset_conversion import cli
from dataset_conversion.convert import RunOptions, SegmenterOptions, run_conversion
from dataset_conversion.pipeline import FrameOptions
from dataset_conversion.sources import RosBagSource
from dataset_conversion.writer import MANIFEST_FILE, NothingToWriteError, converted_inputs
from lerobot_safernav.testing.synthetic import write_sacson_bag


def options(out, **overrides) -> RunOptions:
    frames = FrameOptions(image_size=(85, 64), context_size=overrides.pop("context_size", 5))
    return RunOptions(
        output=out, segmenter=SegmenterOptions(spec="none"), frames=frames, val_fraction=0.0, **overrides
    )


def bag_source(*paths, **kwargs) -> RosBagSource:
    return RosBagSource(paths=[str(p) for p in paths], **kwargs)


def staging_of(out):
    return out.with_name(out.name + ".staging")


def count_conversions(monkeypatch) -> list[str]:
    """Record the name of every item the conversion starts on."""
    started: list[str] = []
    real = convert.convert_and_stage

    def counting(source, item, *args, **kwargs):
        started.append(item.name)
        return real(source, item, *args, **kwargs)

    monkeypatch.setattr(convert, "convert_and_stage", counting)
    return started


def episode_lengths(manifest: dict) -> list[int]:
    return [ep["num_frames"] for rec in manifest["items"] for ep in rec["episodes"]]


# ---- item 5: up-front checks, no staging after a run that converted nothing, inputs by content ----


def test_an_existing_output_is_refused_before_anything_is_converted(tmp_path, monkeypatch):
    bag = write_bag(tmp_path / "rec.bag")
    out = tmp_path / "dataset"
    out.mkdir()
    started = count_conversions(monkeypatch)
    with pytest.raises(FileExistsError, match=f"{out} exists; pass --overwrite to replace it"):
        run_conversion(bag_source(bag), options(out))
    assert started == [] and not staging_of(out).exists()


def test_a_misspelled_topic_is_refused_before_anything_is_converted(tmp_path, monkeypatch):
    bag = write_bag(tmp_path / "rec.bag")
    out = tmp_path / "dataset"
    started = count_conversions(monkeypatch)
    with pytest.raises(ValueError) as err:
        run_conversion(bag_source(bag, image_topic="/fisheye_image/compresed"), options(out))
    assert str(err.value) == (
        f"{bag}: topic '/fisheye_image/compresed' not in bag (has ['/fisheye_image/compressed', '/odometry']); "
        "set --image-topic or --robot (safernav-convert bags --list-topics shows the topics)"
    )
    assert started == [] and not staging_of(out).exists()
    # with several bags, a topic that is in none of them is refused the same way
    other = write_bag(tmp_path / "more" / "other.bag", duration_s=3.0)
    with pytest.raises(ValueError, match=r"topic '/odom' is in none of the 2 bags .* set --odom-topic"):
        run_conversion(bag_source(bag, other, odom_topic="/odom"), options(out))
    assert started == [] and not staging_of(out).exists()


def test_an_empty_bag_leaves_no_staging_and_its_replacement_is_read(tmp_path):
    """The issue's sequence: an empty bag fails the run; the bag is recorded again at the same path,
    and the same command converts it (it used to repeat the old error until --restart)."""
    bag = write_sacson_bag(tmp_path / "rec.bag", [], [])
    out = tmp_path / "dataset"
    with pytest.raises(NothingToWriteError, match="empty bag: it holds no messages"):
        run_conversion(bag_source(bag), options(out))
    assert not staging_of(out).exists()
    bag.unlink()
    write_bag(bag)
    assert episode_lengths(run_conversion(bag_source(bag), options(out))) == [15, 14]


def test_a_corrected_command_after_a_failed_run_is_not_refused(tmp_path):
    bag = write_bag(tmp_path / "rec.bag")
    out = tmp_path / "dataset"
    with pytest.raises(NothingToWriteError, match="lower --context-size"):
        run_conversion(bag_source(bag), options(out, context_size=20))
    assert not staging_of(out).exists()
    assert episode_lengths(run_conversion(bag_source(bag), options(out))) == [15, 14]


def test_a_replaced_input_is_converted_again_from_a_kept_staging(tmp_path, monkeypatch):
    bag = write_bag(tmp_path / "rec.bag")
    out = tmp_path / "dataset"
    assert episode_lengths(run_conversion(bag_source(bag), options(out, keep_staging=True))) == [15, 14]
    started = count_conversions(monkeypatch)
    run_conversion(bag_source(bag), options(out, keep_staging=True, overwrite=True))
    assert started == []  # unchanged input: the staged item is reused
    bag.unlink()
    write_bag(bag, duration_s=4.0)  # 15 samples, all forward: ViNT's cut keeps 13
    manifest = run_conversion(bag_source(bag), options(out, keep_staging=True, overwrite=True))
    assert started == ["rec"] and episode_lengths(manifest) == [13]
    assert len(list((staging_of(out) / "items").glob("*.npz"))) == 1  # the old episodes are gone


# ---- item 6: messages that fit the cause ----------------------------------------------------------


def _nothing_converted(tmp_path, bag) -> str:
    with pytest.raises(NothingToWriteError) as err:
        run_conversion(bag_source(bag), options(tmp_path / "out"))
    return str(err.value)


def test_the_no_episode_hint_fits_the_cause(tmp_path):
    empty = write_sacson_bag(tmp_path / "empty.bag", [], [])
    message = _nothing_converted(tmp_path, empty)
    assert "an input holds no messages or samples" in message and "--context-size" not in message

    truncated = write_bag(tmp_path / "truncated.bag")
    truncated.write_bytes(truncated.read_bytes()[:20_000])
    message = _nothing_converted(tmp_path, truncated)
    assert f"the first: {truncated}: unreadable bag (" in message
    assert "an input is damaged or truncated" in message and "--context-size" not in message

    short = write_bag(tmp_path / "short.bag", duration_s=2.0)
    message = _nothing_converted(tmp_path, short)
    assert message.endswith(
        "the forward stretches are shorter than a training sample: lower --context-size or convert longer "
        f"drives\n  - {short} (episode short_0: frames 0..4): too short: 5 frames, a training sample needs 11 "
        "(context 5 + current 1 + horizon 5)"
    )


@pytest.mark.parametrize("size", ["1x1", "84x64", "85x63"])
def test_an_image_size_no_policy_can_use_is_refused_before_any_work(size, tmp_path, capsys, monkeypatch):
    bag = write_bag(tmp_path / "rec.bag", duration_s=3.0)
    out = tmp_path / "dataset"
    started = count_conversions(monkeypatch)
    with pytest.raises(SystemExit) as stop:
        cli.main(["bags", str(bag), "-o", str(out), "--segmenter", "none", "--image-size", size])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(
        f"safernav-convert: error: --image-size {size} is smaller than 85x64, the smallest input a policy "
        "reads (vint and safernav 85x64, nomad 96x96;"
    )
    assert started == [] and not staging_of(out).exists()


def test_ctrl_c_says_the_run_can_be_resumed_in_one_line(tmp_path, capsys, monkeypatch):
    bag = write_bag(tmp_path / "rec.bag")
    out = tmp_path / "dataset"
    argv = ["bags", str(bag), "-o", str(out), "--segmenter", "none", "--image-size", "85x64"]
    real = convert.convert_and_stage

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(convert, "convert_and_stage", interrupted)
    assert cli.main(argv) == 130
    assert capsys.readouterr().err.splitlines()[-1:] == [
        f"safernav-convert: interrupted; the items converted so far are kept in {staging_of(out)}: "
        "run the same command again to resume"
    ]
    monkeypatch.setattr(convert, "convert_and_stage", real)
    assert cli.main(argv) == 0 and json.loads((out / "meta/info.json").read_text())["total_frames"] == 29


# ---- items 7 and 8: a reproducible manifest, a card with the real counts ---------------------------


def test_two_conversions_of_the_same_inputs_write_the_same_manifest(tmp_path):
    """A corrupt JPEG's reason used to hold PIL's ``<_io.BytesIO object at 0x...>``."""
    write_bag(tmp_path / "bags" / "b_corrupt.bag", corrupt_image_at={7})
    for name in ("first", "second"):
        run_conversion(bag_source(tmp_path / "bags"), options(tmp_path / name))
    first, second = (
        json.loads((tmp_path / name / MANIFEST_FILE).read_text()) for name in ("first", "second")
    )
    assert first == second
    reasons = {i["file"]: i["reason"] for i in first["issues"]}
    corrupt = f"{tmp_path / 'bags' / 'b_corrupt.bag'}@/fisheye_image/compressed:1700000000700000000"
    assert reasons[corrupt] == "unreadable image (UnidentifiedImageError: not an image format PIL knows)"


def test_the_dataset_card_says_what_was_converted_with_the_real_counts(tmp_path):
    folder = tmp_path / "bags"
    write_bag(folder / "a_drive.bag")
    write_bag(folder / "b_no_odom.bag", duration_s=2.0, with_odometry=False)
    write_bag(folder / "c_short", duration_s=2.0, ros2_storage="mcap")
    manifest = run_conversion(bag_source(folder), options(tmp_path / "out"))
    assert len(manifest["issues"]) == 2
    card = (tmp_path / "out" / "README.md").read_text()
    assert (
        "SAFER-Nav training data converted from 2 ROS 1 bags and 1 ROS 2 bag (1 converted, 2 skipped): "
        "2 episodes, 29 frames" in card
    )
    assert "| skipped inputs | 2 of 3; issues: 2 (listed in `meta/safernav_conversion.json`) |" in card
    assert "HuRoN/SACSoN frames" not in card and "SACSoN-review" not in card and "2306.01874" not in card
    items = [{"status": "converted", "path": f"/d/t{i}"} for i in range(3)]
    assert converted_inputs({"source": {"kind": "vint"}, "items": items}) == "3 ViNT trajectory folders"
    assert (
        converted_inputs({"source": {"kind": "lerobot", "repo_id": "me/drives"}, "items": items[:1]})
        == "1 episode of the LeRobotDataset `me/drives`"
    )
