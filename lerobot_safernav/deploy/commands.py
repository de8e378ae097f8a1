"""What the deployment loop is configured with and what it answers: ``NavigatorConfig``, ``Command``
(with its stop reasons), and the requests ``step_navigators`` passes between its phases."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from torch import Tensor

from lerobot_safernav.deploy import navigation
from lerobot_safernav.deploy.encoder_cache import EncodedFrame
from lerobot_safernav.deploy.realtime import OVERRUN_MODES

GOAL_REACHED = "goal_reached"
WAYPOINT_TIMEOUT = "waypoint_timeout"
SEGMENTATION_MISSING = "segmentation_missing"
NO_WAYPOINT_YET = "no_waypoint_yet"
POLICY_NAN = "policy_nan"


@dataclass
class NavigatorConfig:
    """Deployment settings; defaults from ViNT / CARE / the paper (see ``navigation``)."""

    waypoint_index: int | None = None
    """Predicted waypoint the PD controller steers to; None: the policy config's ``waypoint_index``
    (saved with the checkpoint; navigate.py's 2 by default). The Navigator holds the resolved value."""
    close_threshold: float | None = None
    """None: the policy config's ``close_threshold`` (navigate.py's 3)."""
    radius: int | None = None
    """None: the policy config's ``localization_radius`` (navigate.py's 4)."""
    goal_node: int = -1
    """-1: the topomap's last node."""
    start_node: int = 0
    """Initial localization (navigate.py starts at 0)."""
    max_v: float = navigation.DEFAULT_MAX_V
    max_w: float = navigation.DEFAULT_MAX_W
    context_fps: float | None = None
    """Context frames per second; None: the policy's training ``fps`` (4 Hz). With a robot slower or
    faster than the training data's, set it so the context frames are as far apart in metres as the
    training frames (e.g. 1 Hz at 0.2 m/s for data 0.2 m per step)."""
    decision_rate_hz: float | None = None
    """How often the policy runs (a new waypoint, localization and command); None: the policy's saved
    ``inference_rate_hz``, else ``context_fps`` (ViNT: one decision per context frame). Higher rates must be a whole multiple of ``context_fps``:
    every decision encodes its frame and the context is that frame and the decision frames 1, 2, ...
    P context periods before it, so a robot can act at 4 Hz on a 1 Hz context."""
    controller_dt: float | None = None
    """DT of the PD controller; None: 1 / decision rate (ViNT: DT = 1 / frame_rate = 0.25 s)."""
    waypoint_timeout_s: float = navigation.DEFAULT_WAYPOINT_TIMEOUT_S
    max_mask_age_frames: int = 2
    """A missing mask is replaced by the last one for at most this many context frames (0.5 s at 4 Hz)."""
    context_tolerance_s: float = 0.01
    """A frame this much before its context slot still counts as on time (timestamp jitter)."""
    encoder_backend: str = "channels_last"
    """Per-frame and per-goal encoders: "channels_last" (default; torch), "eager" (the model's own layout) or
    "onnxruntime" (ONNX Runtime, the fastest step on a CPU: ``bench/bench_deploy.py``,
    ``results/deploy/README.md``; exported once and cached on disk, CPU only); all give the same outputs to
    1e-5 (see ``encoder_cache``, ``onnx_encoders``)."""
    camera_fps: float | None = None
    """Rate the frames arrive at; with it the navigator counts the frames missing between consecutive
    timestamps (the loop was busy, or the camera stalled) and logs them (``deploy.realtime``)."""
    overrun: str = "drop"
    """A step slower than ``max_step_s``: "drop" counts and logs it and goes on with the newest frame
    (the frames that arrived meanwhile are skipped); "stop" stops the robot (reason fell_behind) until
    ``reset()``."""
    max_step_s: float | None = None
    """Compute budget of one step; None: one decision period (0.25 s at 4 Hz)."""
    encoder_dtype: str = "float32"
    """Precision of the per-frame and per-goal encoders: "float32" (the reference) or "bfloat16" (bf16
    autocast, faster on CPUs with AMX-BF16; the decoder and heads stay float32; see ``encoder_cache``)."""

    def __post_init__(self) -> None:
        if self.max_mask_age_frames < 0:
            raise ValueError(f"max_mask_age_frames must be >= 0, got {self.max_mask_age_frames}")
        if self.waypoint_timeout_s <= 0:
            raise ValueError(f"waypoint_timeout_s must be positive, got {self.waypoint_timeout_s}")
        if self.max_v < 0 or self.max_w < 0:
            raise ValueError(f"velocity limits must be >= 0, got max_v={self.max_v}, max_w={self.max_w}")
        if self.overrun not in OVERRUN_MODES:
            raise ValueError(f"overrun must be one of {OVERRUN_MODES}, got {self.overrun!r}")
        if self.camera_fps is not None and self.camera_fps <= 0:
            raise ValueError(f"camera_fps must be positive, got {self.camera_fps}")


@dataclass
class Command:
    """What one ``step`` / ``command_at`` decided. v in m/s, w in rad/s (counter-clockwise positive)."""

    v: float
    w: float
    reached_goal: bool
    closest_node: int
    gamma: float | None = None  # blend weight of this step (None: no blending, e.g. vint)
    waypoint: np.ndarray | None = None  # (4,) followed waypoint, metres, robot frame
    distances: np.ndarray | None = None  # (K,) temporal distances of the candidate nodes
    stopped_reason: str | None = (
        None  # goal_reached | waypoint_timeout | segmentation_missing | no_waypoint_yet | policy_nan
    )
    timestamp: float = 0.0
    stepped: bool = False  # the model ran on this call (a new context frame)
    candidate_start: int | None = None  # node of distances[0]
    chunk: np.ndarray | None = None  # (H, 4) blended metric waypoints of the followed candidate
    main_chunk: np.ndarray | None = None  # (H, 4) main action of that candidate (metres)
    seg_chunk: np.ndarray | None = None  # (H, 4) segmentation-only action (metres), safernav only
    samples: np.ndarray | None = None  # (S, H, 4) the followed candidate's sampled trajectories (nomad)
    mask_age: int | None = None  # context frames since the current frame's mask was produced
    compute_s: float | None = None  # wall time of this step() call
    dropped_frames: int = 0  # camera frames missed since reset (NavigatorConfig.camera_fps)
    late_steps: int = 0  # steps over NavigatorConfig.max_step_s since reset

    @property
    def stopped(self) -> bool:
        return self.stopped_reason is not None


@dataclass
class FrameRequest:
    """A decision's frame, waiting to be encoded: its preprocessed RGB and mask, or a held mask's
    tokens (then only the RGB is encoded)."""

    frame_id: int
    rgb: Tensor  # (1, 3, H, W)
    timestamp: float
    subgoal: int | None = None  # a node chosen by the caller (privileged localization), or None
    mask: Tensor | None = None  # (1, 1, H, W)
    seg_tokens: Tensor | None = None  # (G, d) of a held mask: no mask encoding needed
    mask_age: int = 0


@dataclass
class DecisionRequest:
    """A decision's context and candidate goals, waiting for the network's outputs."""

    timestamp: float
    frame: EncodedFrame
    nodes: range
    context: list[EncodedFrame]
    goal_images: Tensor  # (K, 3, H, W)
    subgoal: int | None = None
