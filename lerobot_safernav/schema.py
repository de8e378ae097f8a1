"""The one dataset schema that every SAFER-Nav data source writes and every policy reads.

The embedded demo data, the HuRoN/SACSoN conversion (`dataset_conversion/`) and the simulator
all write frames through :func:`create_dataset` / :func:`write_episode`, and the policies call
:func:`validate_dataset_features` on the dataset they are trained on, so a dataset that does not
match fails early with the key at fault instead of deep inside a forward pass.

Per frame (one frame = one step of the policy's frame rate, :data:`DEFAULT_FPS` = 4 Hz as in
ViNT's processing of SACSoN):

================================  =========  ================  ===============================================
key                               dtype      shape             meaning / unit
================================  =========  ================  ===============================================
``observation.image``             image or   (H, W, 3) uint8   RGB camera frame
                                  video
``observation.mask``              image or   (H, W, 3) uint8   traversability mask, 255 = traversable floor,
                                  video                        0 = not traversable, the 3 channels equal
``pose``                          float32    (3,)              robot pose in the episode's world frame:
                                                               x [m], y [m], yaw [rad]
``action``                        float32    (20,)             the next H=5 poses in the robot frame of this
                                                               frame, flattened (x [m], y [m], cos yaw, sin yaw)
                                                               per waypoint; x forward, y left. Past the end of
                                                               an episode the last pose repeats (as ViNT pads).
================================  =========  ================  ===============================================

The metric spacing between frames (metres per step, ViNT's ``metric_waypoint_spacing``) is a
property of the data source and is recorded in the pose feature's ``info`` block.

Masks are stored as 3-channel images rather than 1-channel arrays because LeRobot 0.6.1 rejects
1-channel uint8 images and would mean/std-normalize a numeric ``observation.*`` array per pixel;
as images they are compact and visible in ``lerobot-dataset-viz``.

Storage (:data:`STORAGE_FORMATS`, chosen when a dataset is created): ``image`` stores PNG in the
parquet files (exact, the default); ``video`` stores both keys as lossless H.264 (:func:`video_encoder`):
masks come back bit-exact, RGB within 2/255 (the RGB -> YUV 4:4:4 rounding). Video loads the policies'
26-frame windows faster, the more so for larger frames (``bench/bench_loader.py`` compares the formats
per worker), because ``datasets`` decodes every image column of every queried row for each
``observation.*`` key (106 PNG decodes per window) while video keys are decoded by timestamp (52 frames).

Stored size: one dataset serves every policy, so writers store 4:3 frames of
:data:`DEFAULT_STORED_SIZE` = 128x96 (W x H; the 4:3 crop of the source, as ViNT's loader crops),
which covers ViNT's and SAFER-Nav's 85x64 input and NoMaD's 96x96; each policy's processor resizes to
its own input as its reference loader does (PIL's antialiased bicubic for RGB, nearest for masks;
``processor_navigation``). Datasets stored at the policy input, e.g. 85x64, keep working for
``vint``/``safernav`` (no resize) and are refused by ``nomad`` with the command that makes a larger one.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_FPS = 4
DEFAULT_IMAGE_SIZE = (64, 85)  # (height, width): ViNT's and SAFER-Nav's 85x64 (W x H) policy input
DEFAULT_STORED_SIZE = (96, 128)  # (height, width) writers store: 4:3, covering 85x64 and NoMaD's 96x96
HORIZON = 5
WAYPOINT_DIM = 4
DEFAULT_TASK = "Navigate to the goal."

IMAGE_KEY = "observation.image"
MASK_KEY = "observation.mask"
# Not an `observation.*` key on purpose: LeRobot gives every `observation.*` key the policy's
# 26-frame window, and each (key, frame) query decodes every image of that row; the policies
# do not need poses, which serve the labels (`action`) and provenance.
POSE_KEY = "pose"
ACTION_KEY = "action"
# Not stored in datasets: at inference the goal image (a topological-map node) is passed under this key.
GOAL_IMAGE_KEY = "observation.goal_image"

# "image": PNG in parquet (exact); "video": lossless H.264 per key (see the module docstring).
STORAGE_FORMATS = ("image", "video")
DEFAULT_STORAGE = "image"

POSE_NAMES = ["x", "y", "yaw"]
WAYPOINT_NAMES = ["x", "y", "cos_yaw", "sin_yaw"]
ACTION_NAMES = [f"wp{h}_{n}" for h in range(HORIZON) for n in WAYPOINT_NAMES]


class SchemaError(ValueError):
    """A dataset or a frame does not follow the SAFER-Nav schema."""


# Where a dataset's masks come from, recorded in ``features[MASK_KEY]["info"][MASK_SOURCE_INFO_KEY]``.
MASK_SOURCE_INFO_KEY = "mask_source"
PLACEHOLDER_MASK_BACKEND = "none"  # safernav-convert --segmenter none: every pixel non-traversable
REAL_MASKS_HELP = (
    "convert it with real masks: safernav-convert ... --segmenter oneformer[:MODEL_ID_OR_DIR] | "
    "segformer[:MODEL_ID_OR_DIR] | masks:PNG_FOLDER"
)


def mask_source_record(backend: str, **details: Any) -> dict[str, Any]:
    """The mask provenance a writer records: ``backend`` ("oneformer", "segformer", "masks", "simulator",
    or "none" for placeholders) plus what identifies it (model id, revision, class ids, ...)."""
    return {"backend": str(backend), "placeholder": backend == PLACEHOLDER_MASK_BACKEND, **details}


def mask_source_of(features: Mapping[str, Mapping[str, Any]]) -> dict[str, Any] | None:
    """The mask provenance a dataset records, or None for a dataset written without one."""
    info = (features.get(MASK_KEY) or {}).get("info") or {}
    record = info.get(MASK_SOURCE_INFO_KEY)
    return dict(record) if isinstance(record, Mapping) else None


def require_real_masks(
    features: Mapping[str, Mapping[str, Any]], source: str = "dataset", *, allow_unrecorded: bool = False
) -> dict | None:
    """Raise :class:`SchemaError` if the dataset's masks are placeholders, or (unless
    ``allow_unrecorded``) if the dataset does not record where its masks come from."""
    record = mask_source_of(features)
    if record is None:
        if allow_unrecorded:
            return None
        raise SchemaError(
            f"{source}: '{MASK_KEY}' does not record what produced its masks (info.{MASK_SOURCE_INFO_KEY}), so they may be "
            f"placeholders; {REAL_MASKS_HELP}, or pass --policy.allow_unrecorded_masks=true if you know they are real"
        )
    if record.get("placeholder") or record.get("backend") == PLACEHOLDER_MASK_BACKEND:
        raise SchemaError(
            f"{source}: its masks are placeholders (written with --segmenter none: every pixel non-traversable), "
            f"which would teach safernav that obstacles are everywhere; {REAL_MASKS_HELP}"
        )
    return record


def check_storage(storage: str) -> str:
    if storage not in STORAGE_FORMATS:
        raise SchemaError(f"storage '{storage}' is not one of {list(STORAGE_FORMATS)}")
    return storage


def video_encoder():
    """LeRobot's encoder settings for ``video`` storage: H.264 at CRF 0 (lossless) in YUV 4:4:4.

    Not LeRobot's default (AV1, 4:2:0, CRF 30): chroma subsampling and lossy coding smear the masks'
    floor/obstacle edges, which the obstacle analysis (safe target, rho, gamma) reads pixel by pixel.
    GOP 2 keeps a random 26-frame window cheap to seek; ``fast_decode`` (x264's fastdecode tuning:
    no CABAC, no deblocking) trades a little size for cheaper decoding (``bench/bench_loader.py``'s
    ``video-slow`` variant is the same storage without it)."""
    from lerobot.configs.video import RGBEncoderConfig

    return RGBEncoderConfig(vcodec="h264", pix_fmt="yuv444p", crf=0, g=2, fast_decode=1)


def dataset_features(
    height: int,
    width: int,
    metric_waypoint_spacing: float,
    mask_source: Mapping[str, Any] | None = None,
    storage: str = DEFAULT_STORAGE,
) -> dict[str, dict[str, Any]]:
    """LeRobot feature spec of a SAFER-Nav dataset with frames of ``height`` x ``width`` pixels.

    ``mask_source`` (see :func:`mask_source_record`) is recorded in the mask feature's ``info``;
    ``storage`` is ``image`` (PNG) or ``video`` (lossless H.264), see :data:`STORAGE_FORMATS`."""
    dtype = check_storage(storage)
    image_names = ["height", "width", "channels"]
    mask = {"dtype": dtype, "shape": (height, width, 3), "names": image_names}
    if mask_source is not None:
        mask["info"] = {MASK_SOURCE_INFO_KEY: dict(mask_source)}
    return {
        IMAGE_KEY: {"dtype": dtype, "shape": (height, width, 3), "names": image_names},
        MASK_KEY: mask,
        POSE_KEY: {
            "dtype": "float32",
            "shape": (3,),
            "names": POSE_NAMES,
            "info": {"metric_waypoint_spacing": float(metric_waypoint_spacing), "units": "m, m, rad"},
        },
        ACTION_KEY: {"dtype": "float32", "shape": (HORIZON * WAYPOINT_DIM,), "names": ACTION_NAMES},
    }


def validate_dataset_features(features: Mapping[str, Mapping[str, Any]], source: str = "dataset") -> None:
    """Raise :class:`SchemaError` naming ``source`` and the key at fault if ``features`` (a LeRobot
    ``meta.features`` / ``info.json`` features dict) is not a SAFER-Nav dataset."""
    for key in (IMAGE_KEY, MASK_KEY, POSE_KEY, ACTION_KEY):
        if key not in features:
            raise SchemaError(
                f"{source}: feature '{key}' is missing (has {sorted(features)}); "
                "SAFER-Nav datasets are written by lerobot_safernav.schema.write_episode"
            )
    for key in (IMAGE_KEY, MASK_KEY):
        spec = features[key]
        if spec["dtype"] not in ("image", "video"):
            raise SchemaError(
                f"{source}: feature '{key}' has dtype '{spec['dtype']}', expected 'image' or 'video'"
            )
        shape = tuple(spec["shape"])
        if len(shape) != 3 or 3 not in (shape[0], shape[-1]):
            raise SchemaError(f"{source}: feature '{key}' has shape {shape}, expected (H, W, 3)")
    if tuple(features[IMAGE_KEY]["shape"]) != tuple(features[MASK_KEY]["shape"]):
        raise SchemaError(
            f"{source}: '{MASK_KEY}' shape {tuple(features[MASK_KEY]['shape'])} differs from "
            f"'{IMAGE_KEY}' shape {tuple(features[IMAGE_KEY]['shape'])}"
        )
    for key, dim in ((POSE_KEY, 3), (ACTION_KEY, HORIZON * WAYPOINT_DIM)):
        shape = tuple(features[key]["shape"])
        if shape != (dim,):
            raise SchemaError(f"{source}: feature '{key}' has shape {shape}, expected ({dim},)")
    metric_waypoint_spacing_of(features, source)


def metric_waypoint_spacing_of(features: Mapping[str, Mapping[str, Any]], source: str = "dataset") -> float:
    """The metres-per-step recorded by the writer of a SAFER-Nav dataset."""
    info = features[POSE_KEY].get("info") or {}
    if "metric_waypoint_spacing" not in info:
        raise SchemaError(f"{source}: feature '{POSE_KEY}' has no info.metric_waypoint_spacing")
    spacing = float(info["metric_waypoint_spacing"])
    if not np.isfinite(spacing) or spacing <= 0:
        raise SchemaError(f"{source}: info.metric_waypoint_spacing = {spacing} must be a positive number")
    return spacing


def future_waypoints(positions: np.ndarray, yaws: np.ndarray, horizon: int = HORIZON) -> np.ndarray:
    """For every frame t, the poses t+1..t+horizon in the robot frame at t: (T, horizon, 4) of
    (x, y, cos yaw, sin yaw), metres, x forward and y left. Indices past the end repeat the last
    pose, as ViNT's ``_compute_actions`` pads."""
    positions = np.asarray(positions, dtype=np.float64)
    yaws = np.asarray(yaws, dtype=np.float64).reshape(-1)
    num_frames = len(positions)
    future = np.minimum(np.arange(num_frames)[:, None] + np.arange(1, horizon + 1)[None, :], num_frames - 1)
    delta = positions[future] - positions[:, None, :]  # (T, h, 2) world frame
    cos0, sin0 = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    local_x = cos0 * delta[..., 0] + sin0 * delta[..., 1]
    local_y = -sin0 * delta[..., 0] + cos0 * delta[..., 1]
    relative_yaw = yaws[future] - yaws[:, None]
    return np.stack([local_x, local_y, np.cos(relative_yaw), np.sin(relative_yaw)], axis=-1).astype(
        np.float32
    )


def mask_to_image(traversable: np.ndarray) -> np.ndarray:
    """Binary (H, W) traversability mask -> (H, W, 3) uint8 image, 255 where traversable."""
    traversable = np.asarray(traversable)
    if traversable.ndim != 2:
        raise SchemaError(f"mask must be (H, W), got shape {traversable.shape}")
    return np.repeat((traversable.astype(bool).astype(np.uint8) * 255)[..., None], 3, axis=-1)


def image_to_mask(image: np.ndarray) -> np.ndarray:
    """Inverse of :func:`mask_to_image`: (H, W, 3) or (3, H, W), uint8 or float in [0, 1] -> bool (H, W)."""
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[0] == 3 and image.shape[-1] != 3:
        image = np.moveaxis(image, 0, -1)
    threshold = 127 if image.dtype == np.uint8 else 0.5
    return image[..., 0] > threshold


def create_dataset(
    repo_id: str,
    root: str | Path,
    *,
    height: int = DEFAULT_STORED_SIZE[0],
    width: int = DEFAULT_STORED_SIZE[1],
    fps: int = DEFAULT_FPS,
    metric_waypoint_spacing: float,
    mask_source: Mapping[str, Any] | None,
    robot_type: str = "unknown",
    image_writer_threads: int = 0,
    storage: str = DEFAULT_STORAGE,
):
    """Create an empty SAFER-Nav LeRobotDataset v3 at ``root`` (which must not exist); ``mask_source``
    (:func:`mask_source_record`, None only for data without a known source) goes into its metadata;
    ``storage``: ``image`` (PNG) or ``video`` (lossless H.264, :func:`video_encoder`)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    video = check_storage(storage) == "video"
    return LeRobotDataset.create(
        repo_id=repo_id,
        fps=fps,
        features=dataset_features(height, width, metric_waypoint_spacing, mask_source, storage),
        root=root,
        robot_type=robot_type,
        use_videos=video,
        image_writer_threads=image_writer_threads,
        **({"rgb_encoder": video_encoder()} if video else {}),
    )


def validate_episode_arrays(
    rgb: np.ndarray, traversable: np.ndarray, positions: np.ndarray, yaws: np.ndarray, source: str
) -> None:
    """Raise :class:`SchemaError` naming ``source`` if one episode's arrays are inconsistent."""
    num_frames = len(rgb)
    lengths = {
        "rgb": len(rgb),
        "mask": len(traversable),
        "position": len(positions),
        "yaw": len(np.ravel(yaws)),
    }
    if len(set(lengths.values())) != 1:
        raise SchemaError(f"{source}: mismatched lengths {lengths}")
    if num_frames == 0:
        raise SchemaError(f"{source}: empty episode")
    if rgb.ndim != 4 or rgb.shape[-1] != 3 or rgb.dtype != np.uint8:
        raise SchemaError(f"{source}: rgb must be (T, H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if traversable.shape != rgb.shape[:3]:
        raise SchemaError(f"{source}: mask shape {traversable.shape} does not match rgb {rgb.shape[:3]}")
    positions = np.asarray(positions)
    if positions.ndim != 2 or positions.shape[1] != 2:
        raise SchemaError(f"{source}: position must be (T, 2), got {positions.shape}")
    if not (np.isfinite(positions).all() and np.isfinite(yaws).all()):
        raise SchemaError(f"{source}: non-finite (NaN/inf) poses")


def write_episode(
    dataset,
    rgb: np.ndarray,
    traversable: np.ndarray,
    positions: np.ndarray,
    yaws: np.ndarray,
    *,
    task: str = DEFAULT_TASK,
    source: str = "episode",
) -> None:
    """Append one episode (T frames of RGB, binary masks and world-frame poses) and save it."""
    rgb = np.asarray(rgb)
    traversable = np.asarray(traversable)
    yaws = np.asarray(yaws, dtype=np.float64).reshape(-1)
    validate_episode_arrays(rgb, traversable, positions, yaws, source)
    actions = future_waypoints(positions, yaws).reshape(len(rgb), -1)
    poses = np.concatenate(
        [np.asarray(positions, dtype=np.float32), yaws[:, None].astype(np.float32)], axis=1
    )
    for t in range(len(rgb)):
        dataset.add_frame(
            {
                IMAGE_KEY: rgb[t],
                MASK_KEY: mask_to_image(traversable[t]),
                POSE_KEY: poses[t],
                ACTION_KEY: actions[t],
                "task": task,
            }
        )
    dataset.save_episode()


def policy_features(
    height: int = DEFAULT_IMAGE_SIZE[0], width: int = DEFAULT_IMAGE_SIZE[1], *, with_mask: bool = True
):
    """The policy input/output features a SAFER-Nav dataset yields, for building a policy without one
    (imports, tests, the simulator): ({image[, mask]}, {action})."""
    from lerobot.configs.types import FeatureType, PolicyFeature

    inputs = {IMAGE_KEY: PolicyFeature(type=FeatureType.VISUAL, shape=(3, height, width))}
    if with_mask:
        inputs[MASK_KEY] = PolicyFeature(type=FeatureType.VISUAL, shape=(3, height, width))
    outputs = {ACTION_KEY: PolicyFeature(type=FeatureType.ACTION, shape=(HORIZON * WAYPOINT_DIM,))}
    return inputs, outputs
