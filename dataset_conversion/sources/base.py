"""What every data source provides (:class:`DataSource`), and the types and helpers they share.

A source lists its *items* (the unit of splitting, sharding and resuming: a trajectory folder, a
bag file, an episode) in a deterministic order, and loads one item into :class:`RawEpisode`
trajectories (poses, timestamps when known, and a lazy frame reader) plus the :class:`Issue` list
of what was wrong with it. A problem that makes a whole item unusable (no poses, a NaN pose, a
damaged bag) raises :class:`SourceError` naming the file at fault; the conversion records it and
skips the item.

All sources implement one interface, :class:`DataSource`:

* ``kind`` - the source's short name (``"vint"``, ``"rosbag"``, ``"lerobot"``), first in ``describe()``,
  which may narrow it to what was read (``"rosbag1"``, ``"rosbag2"``: the bags' generation);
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
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

VINT_SAMPLE_RATE_HZ = 4.0
# ViNT's process_data_utils.is_backwards: a step is "backwards" when its displacement along the
# previous heading is below this (metres), so standing still also cuts a trajectory.
FORWARD_EPS_M = 1e-5


# Why an input (or a piece of one) gave no episode: Issue.cause / SourceError.cause, which the
# "no episode was converted" error turns into the hint that fits (writer.NOTHING_CONVERTED_HINTS).
CAUSES = (
    "missing_topic",
    "empty_input",
    "unreadable_input",
    "unreadable_image",
    "bad_poses",
    "no_forward_motion",
    "too_short",
)

# "<_io.BytesIO object at 0x7f...>" and the like: an address differs from run to run, so a
# reason holding one would make two conversions of the same inputs write different manifests.
_OBJECT_REPR = re.compile(r"<[^<>]*? at 0x[0-9a-fA-F]+>")


def without_object_reprs(text: str, replacement: str = "the data") -> str:
    """``text`` with every ``<... at 0x...>`` object repr replaced by ``replacement``."""
    return _OBJECT_REPR.sub(replacement, text)


class SourceError(Exception):
    """An input item (or one segment of it) cannot be converted; ``file`` is the file at fault and
    ``cause`` one of :data:`CAUSES` (or "" when none fits)."""

    def __init__(self, file: str | Path, reason: str, cause: str = "") -> None:
        reason = without_object_reprs(reason)
        super().__init__(f"{file}: {reason}")
        self.file = str(file)
        self.reason = reason
        self.cause = cause


@dataclass
class Issue:
    """One problem found in the inputs, as listed in the conversion summary."""

    item: str
    file: str
    reason: str
    cause: str = ""  # one of CAUSES, or "" when none fits

    @classmethod
    def of(cls, item: str, err: SourceError) -> Issue:
        return cls(item, err.file, err.reason, err.cause)

    def to_dict(self) -> dict[str, str]:
        return {"item": self.item, "file": self.file, "reason": self.reason, "cause": self.cause}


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
    motion_cut: str = "forward_runs"  # a MOTION_CUTS key: raw recordings take ViNT's filter_backwards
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
            motion_cut=self.motion_cut,
            extra=dict(self.extra),
        )


def decode_rgb(data: bytes, file: str) -> np.ndarray:
    """Decode JPEG/PNG bytes to an (H, W, 3) uint8 RGB array with PIL (ViNT's loader uses PIL)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as pil:
            return np.asarray(pil.convert("RGB"))
    except Exception as err:  # PIL raises OSError, SyntaxError, ValueError... for bad data
        # PIL's message names the BytesIO object (an address); ``file`` already names the input
        detail = "not an image format PIL knows" if isinstance(err, UnidentifiedImageError) else str(err)
        raise SourceError(
            file, f"unreadable image ({type(err).__name__}: {detail})", "unreadable_image"
        ) from err


def read_rgb_file(path: Path) -> np.ndarray:
    try:
        data = path.read_bytes()
    except OSError as err:
        raise SourceError(path, f"unreadable image ({err})", "unreadable_image") from err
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
            "bad_poses",
        )


def _forward_runs(positions: np.ndarray, yaws: np.ndarray, eps: float) -> list[tuple[int, int]]:
    """(first, last) step indices of the maximal runs of forward steps; step j goes from frame j to
    frame j+1 and is forward when its displacement along heading yaw[j] is >= ``eps`` (ViNT's
    ``is_backwards`` test, negated)."""
    if len(positions) < 2:
        return []
    delta = np.diff(positions, axis=0)
    along = delta[:, 0] * np.cos(yaws[:-1]) + delta[:, 1] * np.sin(yaws[:-1])
    runs, start = [], None
    for j, is_forward in enumerate(along >= eps):
        if is_forward and start is None:
            start = j
        elif not is_forward and start is not None:
            runs.append((start, j - 1))
            start = None
    if start is not None:
        runs.append((start, len(along) - 1))
    return runs


def forward_segments(
    positions: np.ndarray, yaws: np.ndarray, eps: float = FORWARD_EPS_M
) -> list[tuple[int, int]]:
    """[start, stop) frame ranges of the maximal forward-moving runs, both ends kept: the project's
    cut for trajectories (ViNT folders, LeRobotDatasets).

    A run of forward steps a..b (step j: frame j -> j+1) gives the frames a..b+1, so a trajectory
    that only moves forward is kept whole and cutting twice cuts nothing more; ViNT folders,
    already cut by ViNT's ``filter_backwards``, lose no frame (ViNT trains on them whole)."""
    return [(a, b + 2) for a, b in _forward_runs(positions, yaws, eps)]


def vint_filter_backwards(
    positions: np.ndarray, yaws: np.ndarray, eps: float = FORWARD_EPS_M
) -> list[tuple[int, int]]:
    """[start, stop) frame ranges that ViNT's ``process_data_utils.filter_backwards`` (default slacks)
    keeps: the cut ViNT's ``process_bags.py`` applies to a raw recording, used for raw bags.

    ViNT keeps, of a run of forward steps a..b, the frames a..b: the frame the run's last step
    reaches is not kept. A run that ends with the recording's last step keeps only a..b-1 (ViNT
    closes it at that step without adding its first frame), so the recording's last two frames are
    dropped, and a run of only the last step yields nothing."""
    last_step = len(positions) - 2
    spans = []
    for a, b in _forward_runs(positions, yaws, eps):
        stop = b if b == last_step else b + 1
        if stop > a:
            spans.append((a, stop))
    return spans


# RawEpisode.motion_cut: how pipeline.motion_segments cuts a trajectory, and how the manifest says it.
MOTION_CUTS = {
    "vint_filter_backwards": (
        vint_filter_backwards,
        "ViNT's filter_backwards (as process_bags.py): of each run of forward steps, the frames before "
        "its last step; the recording's last 2 frames dropped",
    ),
    "forward_runs": (
        forward_segments,
        "each run of forward steps whole, both ends kept (ViNT folders are already cut by ViNT)",
    ),
}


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
