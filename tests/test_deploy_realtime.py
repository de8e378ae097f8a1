"""Keeping up with the camera: missed-frame counting, late steps (drop or stop), the camera-rate replay."""

import numpy as np
import pytest

from lerobot_safernav.deploy.commands import NavigatorConfig
from lerobot_safernav.deploy.navigation import Topomap
from lerobot_safernav.deploy.navigator import Navigator
from lerobot_safernav.deploy.realtime import FELL_BEHIND, missed_frames, replay_at_camera_rate
from lerobot_safernav.testing.random_policy import random_policy

FAR_GOAL = dict(radius=1, close_threshold=-np.inf)


def frames(n, seed=0, height=64, width=85):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for _ in range(n)]


@pytest.fixture(scope="module")
def vint():
    return random_policy("vint", seed=1)


@pytest.fixture(scope="module")
def topomap():
    return Topomap(frames(20, seed=99, height=12, width=16))


def test_missed_frames_by_hand():
    assert missed_frames(None, 1.0, 15.0) == 0 and missed_frames(0.0, 1.0, None) == 0
    assert missed_frames(0.0, 0.25, 4.0) == 0  # the next frame
    assert missed_frames(0.0, 0.30, 4.0) == 0  # jitter within half a period
    assert missed_frames(0.0, 0.75, 4.0) == 2
    assert missed_frames(1.0, 1.0 + 5 / 15, 15.0) == 4


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now

    def sleep(self, seconds):
        self.now += max(0.0, seconds)


class CostlyNavigator:
    """Stands in for a Navigator whose steps cost ``cost(i)`` seconds of the fake clock."""

    def __init__(self, clock, cost):
        self.clock, self.cost, self.timestamps = clock, cost, []

    def step(self, rgb, timestamp, mask=None):
        from lerobot_safernav.deploy.commands import Command

        self.clock.now += self.cost(len(self.timestamps))
        self.timestamps.append(timestamp)
        return Command(0.0, 0.0, False, 0, timestamp=timestamp, stepped=True)


def test_replay_steps_on_the_newest_frame_and_counts_the_skipped_ones():
    clock = FakeClock()
    # 10 Hz camera, 20 frames; every step costs 0.25 s: frames 0, 2(.5 s -> frame 2), ... are taken
    nav = CostlyNavigator(clock, lambda i: 0.25)
    record = replay_at_camera_rate(nav, frames(20), 10.0, clock=clock, sleep=clock.sleep)
    # t=0 frame 0; busy until .25 -> newest frame 2; .5 -> 5; .75 -> 7; 1.0 -> 10; ... 2.0 -> the last, 19
    assert record.stepped_frames == [0, 2, 5, 7, 10, 12, 15, 17, 19]
    assert record.dropped_frames == 20 - 9
    assert nav.timestamps == pytest.approx([i / 10 for i in record.stepped_frames])
    assert record.compute_s == pytest.approx([0.25] * 9)

    fast = CostlyNavigator(clock := FakeClock(), lambda i: 0.01)
    record = replay_at_camera_rate(fast, frames(5), 4.0, clock=clock, sleep=clock.sleep)
    assert record.stepped_frames == [0, 1, 2, 3, 4] and record.dropped_frames == 0  # waits for each frame
    with pytest.raises(ValueError, match="fps must be positive"):
        replay_at_camera_rate(fast, frames(2), 0.0)


def test_navigator_counts_dropped_frames_from_timestamps(vint, topomap):
    navigator = Navigator(vint, topomap, config=NavigatorConfig(camera_fps=4.0, **FAR_GOAL))
    times = [0.0, 0.25, 1.0, 1.25, 2.5]  # 2 frames missing before 1.0, 4 before 2.5
    cmds = [navigator.step(img, t) for img, t in zip(frames(5), times)]
    assert [c.dropped_frames for c in cmds] == [0, 0, 2, 2, 6]
    assert all(c.compute_s is not None and c.compute_s > 0 for c in cmds)
    navigator.reset()
    assert navigator.step(frames(1)[0], 0.0).dropped_frames == 0


def test_a_late_step_is_counted_or_stops_the_robot_per_config(vint, topomap):
    """Every decision is over a 1 us budget; the first after a reset (the backends' warm-up) is exempt."""
    imgs = frames(4)
    tolerant = Navigator(vint, topomap, config=NavigatorConfig(max_step_s=1e-6, **FAR_GOAL))
    cmds = [tolerant.step(img, 0.25 * i) for i, img in enumerate(imgs)]
    assert [c.late_steps for c in cmds] == [0, 1, 2, 3] and not any(c.stopped for c in cmds)

    strict = Navigator(vint, topomap, config=NavigatorConfig(max_step_s=1e-6, overrun="stop", **FAR_GOAL))
    cmds = [strict.step(img, 0.25 * i) for i, img in enumerate(imgs)]
    assert [c.stopped_reason for c in cmds] == [None, FELL_BEHIND, FELL_BEHIND, FELL_BEHIND]  # latched
    assert (cmds[1].v, cmds[1].w) == (0.0, 0.0) and cmds[1].stepped and cmds[-1].late_steps == 1
    assert strict.command_at(1.1).stopped
    strict.reset()
    assert not strict.step(imgs[0], 0.0).stopped  # a reset clears the stop; its first decision is exempt

    generous = Navigator(vint, topomap, config=NavigatorConfig(overrun="stop", **FAR_GOAL))
    assert not any(generous.step(img, 0.25 * i).stopped for i, img in enumerate(imgs))  # 250 ms budget
    with pytest.raises(ValueError, match="overrun must be one of"):
        NavigatorConfig(overrun="ignore")


def test_replay_cli_realtime_writes_timing(tmp_path, vint, capsys):
    import json

    from lerobot_safernav.deploy.replay import main

    folder = tmp_path / "frames"
    folder.mkdir()
    from PIL import Image

    for i, img in enumerate(frames(8, height=120, width=160)):
        Image.fromarray(img).save(folder / f"{i}.jpg")
    vint.save_pretrained(tmp_path / "vint")
    out = tmp_path / "timed"
    # 8 frames at 40 Hz (25 ms apart): steps of tens of ms skip frames, which both counts must agree on
    main(
        ["--policy", str(tmp_path / "vint"), "--frames", str(folder), "--out", str(out), "--realtime"]
        + ["--camera-fps", "40", "--topomap-every", "1", "--close-threshold=-inf"]
    )
    printed = capsys.readouterr().out
    timing = json.loads((out / "timing.json").read_text())
    summary, steps = timing["summary"], timing["steps"]
    assert summary["camera_fps"] == 40.0 and 1 <= summary["frames_offered"] <= 8
    assert summary["frames_stepped"] == len(steps) == summary["frames_offered"] - summary["frames_dropped"]
    assert summary["navigator_dropped_frames"] == summary["frames_dropped"]  # the navigator saw the gaps
    assert f"{summary['frames_dropped']} dropped" in printed and "timing.json" in printed
    assert max(s["compute_ms"] for s in steps) == pytest.approx(summary["step_ms_max"])
    assert [s["frame"] for s in steps] == sorted({s["frame"] for s in steps})
