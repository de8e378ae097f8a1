"""Keeping up with the camera: dropped frames, late steps, and a replay at the camera's rate.

A robot's loop takes the newest camera frame when the previous step is done; frames that arrived
meanwhile are skipped. That is harmless while every *decision* (4 Hz) still runs on time, and
dangerous when a step takes longer than a decision period: the context frames drift apart and the
commands age. The :class:`~lerobot_safernav.deploy.navigator.Navigator` therefore

* counts the frames missing between consecutive timestamps, given the camera's rate
  (``NavigatorConfig.camera_fps``; :func:`missed_frames`), and logs them;
* times each step; a step slower than ``NavigatorConfig.max_step_s`` (default: one decision period)
  is *late* (the first decision after a reset, which initializes the backends, is exempt): with ``overrun="drop"`` it is counted and logged and the loop goes on with the newest
  frame, with ``overrun="stop"`` the navigator stops (reason ``fell_behind``) until ``reset()``.

:func:`replay_at_camera_rate` plays a recording against the wall clock as a camera would (frame i
available at i / fps), always stepping on the newest frame, and returns each step's compute time.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

logger = logging.getLogger(__name__)

OVERRUN_MODES = ("drop", "stop")
FELL_BEHIND = "fell_behind"


def missed_frames(previous: float | None, timestamp: float, camera_fps: float | None) -> int:
    """Frames a ``camera_fps`` camera produced strictly between two consecutive frames' timestamps
    (half a period of jitter tolerated); 0 without a rate or a previous frame."""
    if previous is None or not camera_fps:
        return 0
    return max(0, int(math.floor((timestamp - previous) * camera_fps + 0.5)) - 1)


@dataclass
class StepTiming:
    """What the navigator counted since its last reset."""

    frames: int = 0
    dropped_frames: int = 0
    late_steps: int = 0
    last_timestamp: float | None = None

    def arrive(self, timestamp: float, camera_fps: float | None) -> int:
        """Register a frame; returns how many frames were missed just before it (and logs them)."""
        missed = missed_frames(self.last_timestamp, timestamp, camera_fps)
        self.frames += 1
        self.last_timestamp = timestamp
        if missed:
            self.dropped_frames += missed
            logger.warning(
                "t=%.2f s: %d camera frame(s) dropped before this one (%d of %d so far)",
                timestamp,
                missed,
                self.dropped_frames,
                self.frames + self.dropped_frames,
            )
        return missed

    def finish(self, seconds: float, budget_s: float) -> bool:
        """True when a step that took ``seconds`` was late (slower than ``budget_s``); counts it."""
        late = seconds > budget_s
        if late:
            self.late_steps += 1
            logger.warning(
                "a step took %.0f ms, over its %.0f ms budget (%d late so far)",
                1000 * seconds,
                1000 * budget_s,
                self.late_steps,
            )
        return late


@dataclass
class CameraReplay:
    """:func:`replay_at_camera_rate`'s record: which frames were stepped, their commands and times."""

    fps: float
    stepped_frames: list[int]
    commands: list
    compute_s: list[float]
    wall_s: float

    @property
    def dropped_frames(self) -> int:
        """Frames never handed to the navigator (skipped because a step was still running)."""
        if not self.stepped_frames:
            return 0
        return self.stepped_frames[-1] + 1 - len(self.stepped_frames)

    def summary(self) -> dict:
        ms = 1000 * np.asarray(self.compute_s) if self.compute_s else np.zeros(1)
        decisions = [c for c in self.commands if c.stepped]
        return {
            "camera_fps": self.fps,
            "frames_offered": self.stepped_frames[-1] + 1 if self.stepped_frames else 0,
            "frames_stepped": len(self.stepped_frames),
            "frames_dropped": self.dropped_frames,
            "decisions": len(decisions),
            "stopped_reasons": sorted({c.stopped_reason for c in self.commands if c.stopped}),
            "step_ms_median": float(np.median(ms)),
            "step_ms_p95": float(np.percentile(ms, 95)),
            "step_ms_max": float(ms.max()),
            "wall_s": self.wall_s,
        }


def replay_at_camera_rate(
    navigator,
    frames: Sequence[np.ndarray],
    fps: float,
    masks: Sequence[np.ndarray | None] | None = None,
    *,
    stop_on: Callable[[object], bool] | None = None,
    clock: Callable[[], float] = time.perf_counter,
    sleep: Callable[[float], None] = time.sleep,
) -> CameraReplay:
    """Play ``frames`` as a ``fps`` camera would, stepping ``navigator`` on the newest frame each time
    it is free (frame i has timestamp i / fps and is available from then on). Ends after the last
    frame, or when ``stop_on(command)`` is true (default: the goal is reached or the navigator fell
    behind). ``clock`` / ``sleep`` are injectable for tests."""
    if fps <= 0:
        raise ValueError(f"camera fps must be positive, got {fps}")
    stop_on = stop_on or (lambda c: c.reached_goal or c.stopped_reason == FELL_BEHIND)
    start = clock()
    nxt, stepped, commands, compute = 0, [], [], []
    while nxt < len(frames):
        now = clock() - start
        newest = min(len(frames) - 1, int(math.floor(now * fps + 1e-9)))
        if newest < nxt:
            sleep(nxt / fps - now)
            continue
        t0 = clock()
        cmd = navigator.step(frames[newest], newest / fps, None if masks is None else masks[newest])
        compute.append(clock() - t0)
        stepped.append(newest)
        commands.append(cmd)
        nxt = newest + 1
        if stop_on(cmd):
            break
    return CameraReplay(float(fps), stepped, commands, compute, clock() - start)
