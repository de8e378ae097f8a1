"""Per-episode preprocessing: motion filter, gaps, ViNT's crop and resize, segmentation, and the checks
that skip bad data - the same for every source.

Each source trajectory (:class:`~dataset_conversion.sources.RawEpisode`) is

1. cut wherever the robot does not move forward: a step with displacement along the previous
   heading ``dx*cos(yaw) + dy*sin(yaw) < 1e-5`` m (backwards, or standing still; ViNT's
   ``is_backwards``) ends a segment. Which frames of a forward run are kept is the episode's
   ``motion_cut`` (``sources.MOTION_CUTS``): a raw bag keeps exactly what ViNT's
   ``filter_backwards`` keeps, a trajectory (ViNT folder, LeRobotDataset episode) its whole
   forward runs (``FrameOptions.keep_backward`` / ``--keep-backward`` turns the cut off);
2. split at every frame that cannot be decoded: that frame alone is dropped, and the frames before
   and after it become separate episodes (a gap in the data, like a cut), each kept if long enough;
3. per frame: centre-cropped to 4:3 (ViNT's training crop), segmented at the *cropped
   full-resolution* size, then RGB resized with PIL (ViNT's filter) and the mask with nearest
   neighbour to the output size (default 128x96, ``schema.DEFAULT_STORED_SIZE``, or the cropped
   native size), in batches.

Every frame an item loses is counted by reason (:class:`FrameTally`), so the summary and the
manifest say, per input, how many frames were dropped and why.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from dataset_conversion.sources import (
    FORWARD_EPS_M,
    MOTION_CUTS,
    DataSource,
    Issue,
    RawEpisode,
    SourceError,
    SourceItem,
    forward_segments,
)
from lerobot_safernav import schema
from lerobot_safernav.image_ops import center_crop_to_aspect, stored_mask, stored_rgb
from lerobot_safernav.segmentation.base import SegmentationError

DEFAULT_CONTEXT_SIZE = 5  # ViNT's context_size: 5 past frames + the current one
# (W, H) of the smallest policy input, ViNT's and SAFER-Nav's 85x64 (the size at which SAFER-Nav's
# EfficientNet-B0 segmentation encoder yields its 2x2 token grid); NoMaD reads 96x96. Every
# policy's processor resizes stored frames to its input, so a smaller frame would only be upsampled.
MIN_IMAGE_SIZE = (schema.DEFAULT_IMAGE_SIZE[1], schema.DEFAULT_IMAGE_SIZE[0])


def check_image_size(size: tuple[int, int] | None) -> None:
    """Raise ValueError for a stored frame size (W, H) smaller than :data:`MIN_IMAGE_SIZE` (None, the
    native size, is known only once frames are decoded)."""
    if size is None:
        return
    width, height = size
    if width < MIN_IMAGE_SIZE[0] or height < MIN_IMAGE_SIZE[1]:
        raise ValueError(
            f"--image-size {width}x{height} is smaller than {MIN_IMAGE_SIZE[0]}x{MIN_IMAGE_SIZE[1]}, the "
            "smallest input a policy reads (vint and safernav 85x64, nomad 96x96; each processor would "
            "upsample smaller frames): use at least 85x64, or the default 128x96, which serves all three"
        )


@dataclass(frozen=True)
class FrameOptions:
    """How frames are turned into dataset rows."""

    image_size: tuple[int, int] | None = (
        schema.DEFAULT_STORED_SIZE[1],
        schema.DEFAULT_STORED_SIZE[0],
    )  # (W, H); None = native
    context_size: int = DEFAULT_CONTEXT_SIZE
    horizon: int = schema.HORIZON
    batch_size: int = 8
    keep_backward: bool = False  # True: no forward-motion cut (--keep-backward)

    def __post_init__(self) -> None:
        check_image_size(self.image_size)
        if self.context_size < 0:
            raise ValueError(f"--context-size must be >= 0, got {self.context_size}")
        if self.batch_size < 1:
            raise ValueError(f"--batch-size must be >= 1, got {self.batch_size}")

    @property
    def min_frames(self) -> int:
        """Frames one training sample needs: context + the current frame + the action horizon."""
        return self.context_size + 1 + self.horizon

    def to_dict(self) -> dict:
        return {
            "image_size": list(self.image_size) if self.image_size else "native",
            "context_size": self.context_size,
            "horizon": self.horizon,
            "min_frames": self.min_frames,
            "motion_filter": self.motion_filter(),
        }

    def motion_filter(self) -> str:
        if self.keep_backward:
            return "off (--keep-backward): backward and stationary frames kept"
        return (
            f"cut where the step along the previous heading is < {FORWARD_EPS_M} m; raw bags: "
            f"{MOTION_CUTS['vint_filter_backwards'][1]}; other sources: {MOTION_CUTS['forward_runs'][1]}"
        )


# Why frames of an input were dropped (FrameTally keys) and how the summary words it.
DROP_REASONS = {
    "backward_or_stationary": "backward/stationary",
    "forward_run_end": "at forward-run ends (ViNT's filter_backwards)",
    "unreadable_image": "unreadable image",
    "too_short": "in pieces too short for a training sample",
    "episode_error": "in episodes skipped for an error (listed in the issues)",
    "frame_size_mismatch": "in episodes of another frame size",
}


@dataclass
class FrameTally:
    """The frames of one input: how many it had, how many were written, and why the others were dropped."""

    input: int = 0
    kept: int = 0
    dropped: dict[str, int] = field(default_factory=dict)

    def drop(self, reason: str, count: int) -> None:
        if reason not in DROP_REASONS:
            raise KeyError(f"unknown drop reason {reason!r}; expected one of {sorted(DROP_REASONS)}")
        if count > 0:
            self.dropped[reason] = self.dropped.get(reason, 0) + int(count)

    def to_dict(self) -> dict:
        return {
            "input": self.input,
            "kept": self.kept,
            "dropped": {r: self.dropped[r] for r in DROP_REASONS if r in self.dropped},
        }


@dataclass
class ProcessedEpisode:
    """One episode ready for :func:`lerobot_safernav.schema.write_episode`."""

    name: str
    rgb: np.ndarray  # (T, H, W, 3) uint8
    traversable: np.ndarray  # (T, H, W) bool
    positions: np.ndarray  # (T, 2) float64
    yaws: np.ndarray  # (T,) float64
    source: str
    timestamps_s: np.ndarray | None = None  # source times of the frames, when the source has them

    @property
    def num_frames(self) -> int:
        return len(self.rgb)

    def step_lengths(self) -> np.ndarray:
        """Metres travelled between consecutive frames (for the metric waypoint spacing)."""
        return np.linalg.norm(np.diff(self.positions, axis=0), axis=1)

    def time_steps(self) -> np.ndarray | None:
        """Seconds between consecutive frames in the source, or None when it has no timestamps."""
        return None if self.timestamps_s is None else np.diff(np.asarray(self.timestamps_s, dtype=np.float64))


def _segment_name(raw: RawEpisode, k: int, cut: bool) -> str:
    return f"{raw.name}_{k}" if raw.numbered_segments or cut else raw.name


def motion_segments(raw: RawEpisode, options: FrameOptions, tally: FrameTally) -> list[RawEpisode]:
    """``raw`` cut into its forward-moving segments by its ``motion_cut`` (all of it with
    ``keep_backward``); the frames left out are counted as dropped: backward/stationary, and the
    forward-run ends that ViNT's filter_backwards leaves out."""
    if options.keep_backward:
        runs = spans = [(0, raw.num_frames)] if raw.num_frames else []
    else:
        runs = forward_segments(raw.positions, raw.yaws)
        spans = MOTION_CUTS[raw.motion_cut][0](raw.positions, raw.yaws)
    in_runs = sum(stop - start for start, stop in runs)
    tally.drop("backward_or_stationary", raw.num_frames - in_runs)
    # frames of forward runs that ViNT's filter_backwards leaves out (none with "forward_runs")
    tally.drop("forward_run_end", in_runs - sum(stop - start for start, stop in spans))
    cut = spans != [(0, raw.num_frames)]
    segments = []
    for k, (start, stop) in enumerate(spans):
        name = _segment_name(raw, k, cut)
        keys = [f"{name}/{i}" for i in range(stop - start)] if raw.numbered_segments else None
        segments.append(raw if not cut and not raw.numbered_segments else raw.piece(start, stop, name, keys))
    return segments


def readable_pieces(raw: RawEpisode, tally: FrameTally, issues: list[Issue], item: str) -> list[RawEpisode]:
    """Decode every frame once before any model runs; an unreadable frame is dropped alone (with an
    issue naming it) and splits the episode there. An odd-sized frame still skips the episode
    (SourceError). Returns the maximal runs of readable frames."""
    expected = None
    readable = np.zeros(raw.num_frames, dtype=bool)
    for i in range(raw.num_frames):
        try:
            shape = raw.read_frame(i).shape
        except SourceError as err:
            issues.append(Issue.of(item, err))
            continue
        expected = expected or shape
        if shape != expected:
            raise SourceError(
                raw.frame_files[i], f"frame is {shape}, the episode's first frame is {expected}"
            )
        readable[i] = True
    tally.drop("unreadable_image", int((~readable).sum()))
    if readable.all():
        return [raw]
    runs = list(_true_runs(readable))
    return [raw.piece(start, stop, f"{raw.name}_part{j}") for j, (start, stop) in enumerate(runs)]


def _true_runs(flags: np.ndarray) -> Iterator[tuple[int, int]]:
    """[start, stop) ranges of the maximal runs of True in ``flags``."""
    start = None
    for i, flag in enumerate(flags):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            yield start, i
            start = None
    if start is not None:
        yield start, len(flags)


def _read_cropped(raw: RawEpisode, indices: range) -> list[np.ndarray]:
    """Frames ``indices`` of ``raw``, centre-cropped to 4:3; copies, because PIL-decoded arrays
    are read-only and torch warns when it wraps them."""
    return [np.array(center_crop_to_aspect(raw.read_frame(i)), order="C", copy=True) for i in indices]


def process_episode(raw: RawEpisode, segmenter, options: FrameOptions) -> ProcessedEpisode:
    """Crop, segment and resize every frame of ``raw``; raises SourceError/SegmentationError."""
    num = raw.num_frames
    out_size = options.image_size
    rgb = traversable = None
    for start in range(0, num, options.batch_size):
        stop = min(num, start + options.batch_size)
        frames = _read_cropped(raw, range(start, stop))
        # Only SegmentationError (e.g. a missing precomputed mask) skips the episode; a model crash or
        # an out-of-memory error aborts the run, which can then be resumed.
        masks = segmenter.traversable_masks(frames, keys=raw.mask_keys[start:stop])
        if out_size is None:
            out_size = (frames[0].shape[1], frames[0].shape[0])
        if rgb is None:
            rgb = np.empty((num, out_size[1], out_size[0], 3), dtype=np.uint8)
            traversable = np.empty((num, out_size[1], out_size[0]), dtype=bool)
        for j, (frame, mask) in enumerate(zip(frames, masks, strict=True)):
            if mask.shape != frame.shape[:2]:
                raise SegmentationError(
                    f"{raw.frame_files[start + j]}: mask {mask.shape} does not match frame {frame.shape[:2]}"
                )
            # the functions deployment makes camera frames into stored frames with
            rgb[start + j] = stored_rgb(frame, out_size)
            traversable[start + j] = stored_mask(mask, out_size)
    return ProcessedEpisode(
        name=raw.name,
        rgb=rgb,
        traversable=traversable,
        positions=raw.positions,
        yaws=raw.yaws,
        source=raw.source_file,
        timestamps_s=raw.timestamps_s,
    )


def _too_short(item: str, raw: RawEpisode, options: FrameOptions) -> Issue:
    return Issue(
        item,
        raw.source_file,
        f"too short: {raw.num_frames} frames, a training sample needs {options.min_frames} "
        f"(context {options.context_size} + current 1 + horizon {options.horizon})",
        "too_short",
    )


def convert_item(
    source: DataSource, item: SourceItem, segmenter, options: FrameOptions, on_episode
) -> tuple[list[Issue], FrameTally]:
    """Load one source item, cut and split its trajectories (module docstring), and process the
    pieces one at a time, handing each to ``on_episode(index, ProcessedEpisode)`` (which stages it).
    Unusable pieces (too short, odd-sized frames, masks missing) are skipped with an :class:`Issue`;
    an unusable item raises SourceError. Returns the issues and the item's frame tally."""
    raw_episodes, issues = source.load(item)
    tally = FrameTally(input=sum(raw.num_frames for raw in raw_episodes))
    kept = 0
    for raw in raw_episodes:
        segments = motion_segments(raw, options, tally)
        if not segments and raw.num_frames:
            issues.append(
                Issue(
                    item.name,
                    raw.source_file,
                    f"no forward motion in {raw.num_frames} frames",
                    "no_forward_motion",
                )
            )
        for segment in segments:
            if segment.num_frames < options.min_frames:  # too short even before decoding: skip the decoding
                issues.append(_too_short(item.name, segment, options))
                tally.drop("too_short", segment.num_frames)
                continue
            try:
                pieces = readable_pieces(segment, tally, issues, item.name)
            except SourceError as err:
                issues.append(Issue.of(item.name, err))
                tally.drop("episode_error", segment.num_frames)
                continue
            for piece in pieces:
                if piece.num_frames < options.min_frames:
                    issues.append(_too_short(item.name, piece, options))
                    tally.drop("too_short", piece.num_frames)
                    continue
                try:
                    episode = process_episode(piece, segmenter, options)
                except SourceError as err:
                    issues.append(Issue.of(item.name, err))
                    tally.drop("episode_error", piece.num_frames)
                    continue
                except SegmentationError as err:
                    issues.append(Issue(item.name, piece.source_file, str(err)))
                    tally.drop("episode_error", piece.num_frames)
                    continue
                on_episode(kept, episode)
                tally.kept += episode.num_frames
                kept += 1
    return issues, tally
