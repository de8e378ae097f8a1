"""What every data source provides (:class:`DataSource`), and the types and helpers they share.

A source lists its *items* (the unit of splitting, sharding and resuming: a trajectory folder, a
bag file, an episode) in a deterministic order, and loads one item into :class:`RawEpisode`
trajectories (poses, timestamps when known, and a lazy frame reader) plus the :class:`Issue` list
of what was wrong with it. A problem that makes a whole item unusable (no poses, a NaN pose, a
damaged bag) raises :class:`SourceError` naming the file at fault; the conversion records it and
skips the item.

All sources implement one interface, :class:`DataSource`:

* ``kind`` - the source's short name (``"vint"``, ``"rosbag1"``, ``"lerobot"``), first in ``describe()``;
* ``prepare()`` - fetch or check what listing needs, once, before anything else (default: nothing);
* ``list_items()`` -> the items, in a deterministic order, with unique names;
* ``predefined_splits()`` -> {item name: "train" | "val"} shipped with the data, or None (default:
  None, a seeded split is made);
* ``load(item)`` -> (raw episodes, issues) of one item, or raises :class:`SourceError`;
* ``describe()`` -> a JSON-able description for the manifest (its ``root``/``paths`` are left out
  of the run config, so shards from machines with other paths still merge);
* ``output_fps`` -> the written dataset's integer frame rate (default: 4 Hz,
  ``lerobot_safernav.schema.DEFAULT_FPS``).

Every source class derives from :class:`SourceDefaults`, which holds the defaults of the optional
members, so the conversion calls each member on every source and never probes with ``hasattr``.
"""

from __future__ import annotations

import io
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

VINT_SAMPLE_RATE_HZ = 4.0
# ViNT's process_data_utils.is_backwards: a step is "backwards" when its displacement along the
# previous heading is below this (metres), so standing still also cuts a trajectory.
FORWARD_EPS_M = 1e-5


class SourceError(Exception):
    """An input item (or one segment of it) cannot be converted; ``file`` is the file at fault."""

    def __init__(self, file: str | Path, reason: str) -> None:
        super().__init__(f"{file}: {reason}")
        self.file = str(file)
        self.reason = reason


@dataclass
class Issue:
    """One problem found in the inputs, as listed in the conversion summary."""

    item: str
    file: str
    reason: str

    def to_dict(self) -> dict[str, str]:
        return {"item": self.item, "file": self.file, "reason": self.reason}


@dataclass(frozen=True)
class SourceItem:
    """A unit of conversion: its stable ``name`` orders, splits and shards the data set."""

    name: str
    path: str


@dataclass
class RawEpisode:
    """One trajectory (or a piece of one) before preprocessing: poses in its world frame and a frame reader.

    With ``numbered_segments`` (raw bags) its forward segments are named ``<name>_<k>`` and their
    masks keyed ``<name>_<k>/<i>``, as the folders ViNT's ``process_bags.py`` writes; otherwise a
    segment keeps the item's name (``<name>_<k>`` once it is cut) and the per-frame ``mask_keys``.
    """

    name: str
    positions: np.ndarray  # (T, 2) float64, metres
    yaws: np.ndarray  # (T,) float64, radians
    frame_files: list[str]  # what to name when frame i cannot be read
    mask_keys: list[str]  # keys for precomputed masks (PrecomputedMaskFolder); empty with numbered_segments
    read_frame: Callable[[int], np.ndarray]  # i -> (H, W, 3) uint8 RGB; raises SourceError
    source_file: str  # the file to name for episode-level problems
    timestamps_s: np.ndarray | None = None  # (T,) source times of the frames, when the source has them
    numbered_segments: bool = False
    offset: int = 0  # index of frame 0 in the item's trajectory
    item_file: str | None = None  # the item's own file, which names its pieces (default: source_file)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return len(self.positions)

    def piece(self, start: int, stop: int, name: str, mask_keys: list[str] | None = None) -> RawEpisode:
        """Frames ``start:stop`` as an episode of their own, named by the item's file and their
        indices in the item's trajectory, so an issue about it says where it came from."""
        base = self.item_file or self.source_file
        first, last = self.offset + start, self.offset + stop - 1
        read = self.read_frame
        return RawEpisode(
            name=name,
            positions=self.positions[start:stop],
            yaws=self.yaws[start:stop],
            frame_files=self.frame_files[start:stop],
            mask_keys=list(mask_keys) if mask_keys is not None else self.mask_keys[start:stop],
            read_frame=lambda i: read(start + i),
            source_file=f"{base} (episode {name}: frames {first}..{last})",
            timestamps_s=None if self.timestamps_s is None else self.timestamps_s[start:stop],
            offset=first,
            item_file=base,
            extra=dict(self.extra),
        )


def decode_rgb(data: bytes, file: str) -> np.ndarray:
    """Decode JPEG/PNG bytes to an (H, W, 3) uint8 RGB array with PIL (ViNT's loader uses PIL)."""
    from PIL import Image

    try:
        with Image.open(io.BytesIO(data)) as pil:
            return np.asarray(pil.convert("RGB"))
    except Exception as err:  # PIL raises OSError, SyntaxError, ValueError... for bad data
        raise SourceError(file, f"unreadable image ({type(err).__name__}: {err})") from err


def read_rgb_file(path: Path) -> np.ndarray:
    try:
        data = path.read_bytes()
    except OSError as err:
        raise SourceError(path, f"unreadable image ({err})") from err
    return decode_rgb(data, str(path))


def first_non_finite(positions: np.ndarray, yaws: np.ndarray) -> int | None:
    bad = ~(np.isfinite(positions).all(axis=1) & np.isfinite(yaws))
    return int(np.argmax(bad)) if bad.any() else None


def check_poses(positions: np.ndarray, yaws: np.ndarray, file: str) -> None:
    """Raise SourceError naming ``file`` for NaN/inf poses (with the first bad frame)."""
    bad = first_non_finite(positions, yaws)
    if bad is not None:
        raise SourceError(
            file,
            f"non-finite pose at frame {bad}: position {positions[bad].tolist()}, yaw {float(yaws[bad])}",
        )


def forward_segments(
    positions: np.ndarray, yaws: np.ndarray, eps: float = FORWARD_EPS_M
) -> list[tuple[int, int]]:
    """[start, stop) frame ranges of maximal forward-moving runs, as ViNT's ``filter_backwards`` cuts.

    Step i-1 -> i is forward when its displacement projected on heading yaw[i-1] is >= ``eps``;
    a run of forward steps a..b (step indices) gives the frames a-1..b.
    """
    if len(positions) < 2:
        return []
    delta = np.diff(positions, axis=0)
    along = delta[:, 0] * np.cos(yaws[:-1]) + delta[:, 1] * np.sin(yaws[:-1])
    forward = along >= eps  # forward[j] is the step from frame j to frame j+1
    segments, start = [], None
    for j, is_forward in enumerate(forward):
        if is_forward and start is None:
            start = j
        elif not is_forward and start is not None:
            segments.append((start, j + 1))
            start = None
    if start is not None:
        segments.append((start, len(positions)))
    return segments


@runtime_checkable
class DataSource(Protocol):
    """What the conversion (``convert``, ``pipeline``, ``cli``) needs from a reader of one on-disk format."""

    kind: str  # short name of the format, recorded first in describe() (and so in the run config)

    def prepare(self) -> None:
        """Make the inputs available and check the options against them (e.g. download a Hub dataset,
        check its keys); called once by ``run_conversion`` before :meth:`list_items`. Raises
        ValueError/FileNotFoundError for unusable options. Default (:class:`SourceDefaults`): nothing."""
        ...

    def list_items(self) -> list[SourceItem]:
        """Every item, in a deterministic order, with unique names; raises FileNotFoundError when
        there is nothing to convert."""
        ...

    def predefined_splits(self) -> dict[str, str] | None:
        """{item name: "train" | "val"} shipped with the data (ViNT's ``data_splits``), or None for a
        seeded split (``splits.assign_splits``). Default (:class:`SourceDefaults`): None."""
        ...

    def load(self, item: SourceItem) -> tuple[list[RawEpisode], list[Issue]]:
        """The raw trajectories of one item (before the motion cut and frame drops, which ``pipeline``
        applies to every source alike) and the problems found; raises :class:`SourceError` naming the
        file at fault when the item is unusable as a whole. Runs in worker processes, so a source
        must pickle."""
        ...

    def describe(self) -> dict[str, Any]:
        """A JSON-able description of the source and its options, starting with ``kind``, for the
        manifest; everything but ``root``/``paths`` goes into the run config that resumed runs and
        merged shards must match."""
        ...

    @property
    def output_fps(self) -> int:
        """Frames per second of the written dataset (LeRobot stores an integer); raises ValueError
        when the source's rate is not one. Default (:class:`SourceDefaults`): ViNT's 4 Hz,
        ``lerobot_safernav.schema.DEFAULT_FPS`` (trajectory folders are sampled at it, LeRobotDataset
        sources resampled to it)."""
        ...


class SourceDefaults:
    """The default implementations of :class:`DataSource`'s optional members; every source class
    derives from it and overrides what its format needs (a source still defines ``kind``,
    ``list_items``, ``load`` and ``describe`` itself)."""

    def prepare(self) -> None:
        """Nothing to fetch or check: the inputs are local files, checked as they are listed and loaded."""

    def predefined_splits(self) -> dict[str, str] | None:
        """No split ships with the data: the conversion makes a seeded one."""
        return None

    @property
    def output_fps(self) -> int:
        """ViNT's 4 Hz (``lerobot_safernav.schema.DEFAULT_FPS``)."""
        from lerobot_safernav import schema  # imported here: the package pulls in LeRobot

        return schema.DEFAULT_FPS
