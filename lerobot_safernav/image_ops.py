"""Image preprocessing shared by dataset conversion and deployment.

ViNT's training loader (``vint_train/data/data_utils.py::resize_and_aspect_crop``) centre-crops a
frame that is wider than tall to a 4:3 aspect ratio, then resizes it with PIL's ``Image.resize`` at
its default resampling filter. Dataset conversion stores frames so (:func:`stored_rgb`,
:func:`stored_mask`), and deployment makes each camera frame into a stored frame with the same
functions before the policy processor's resize, so a policy sees the pixels it was trained on.

Conventions: images are numpy arrays in HWC (RGB) or HW (masks) layout; sizes are given as
``(width, height)`` as PIL and ViNT's configs (``image_size: [85, 64]``) write them.
"""

from __future__ import annotations

import numpy as np
from PIL import Image

VINT_ASPECT_RATIO = 4 / 3
# PIL's default filter for Image.resize on RGB images (Pillow >= 7: BICUBIC; only modes "1"/"P"
# default to NEAREST). ViNT calls ``img.resize(image_size)`` without a filter, so this is what its
# released models were trained on; it is passed explicitly so a Pillow default change cannot drift.
RGB_RESAMPLE = Image.Resampling.BICUBIC


def center_crop_box(height: int, width: int, aspect: float = VINT_ASPECT_RATIO) -> tuple[int, int, int, int]:
    """(top, left, crop_height, crop_width) of ViNT's centre crop for a ``height`` x ``width`` frame.

    Frames wider than ``int(height * aspect)`` are cropped to that width; others are left whole.
    The offsets are rounded as ``torchvision.transforms.functional.center_crop`` rounds them, so
    the crop is pixel-identical to ViNT's. (For ``height < width < height * aspect`` ViNT's
    ``center_crop`` would zero-pad to the larger width; we keep the frame as is instead.)
    """
    crop_width = int(height * aspect)
    if width <= crop_width:
        return 0, 0, height, width
    left = int(round((width - crop_width) / 2.0))
    return 0, left, height, crop_width


def center_crop_to_aspect(img: np.ndarray, aspect: float = VINT_ASPECT_RATIO) -> np.ndarray:
    """Centre-crop an HWC image or an HW mask to ``aspect`` (width / height), as ViNT's loader does."""
    img = np.asarray(img)
    if img.ndim not in (2, 3):
        raise ValueError(f"expected an HWC image or HW mask, got shape {img.shape}")
    top, left, crop_h, crop_w = center_crop_box(img.shape[0], img.shape[1], aspect)
    return img[top : top + crop_h, left : left + crop_w]


def parse_size(spec: str) -> tuple[int, int] | None:
    """``"85x64"`` -> (85, 64) (width, height); ``"native"`` -> None (keep the cropped frame's size)."""
    spec = spec.strip().lower()
    if spec == "native":
        return None
    parts = spec.split("x")
    if len(parts) != 2 or not all(p.isdigit() and int(p) > 0 for p in parts):
        raise ValueError(f"image size '{spec}' must be 'native' or WIDTHxHEIGHT, e.g. '85x64'")
    return int(parts[0]), int(parts[1])


def resize_rgb(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resize an HWC uint8 RGB image to ``size`` = (width, height) with PIL, as ViNT's loader does."""
    img = np.asarray(img)
    if img.ndim != 3 or img.shape[-1] != 3 or img.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {img.shape} {img.dtype}")
    width, height = size
    if img.shape[:2] == (height, width):
        return img
    return np.asarray(Image.fromarray(img).resize((width, height), resample=RGB_RESAMPLE))


def nearest_indices(src: int, dst: int) -> np.ndarray:
    """Source index of each destination pixel for nearest resizing: floor(i * src / dst).

    This is the convention of ``cv2.INTER_NEAREST`` and ``torch.nn.functional.interpolate(mode=
    "nearest")``; integer arithmetic keeps it exact for any size.
    """
    return np.minimum((np.arange(dst) * src) // dst, src - 1)


def resize_mask_nearest(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of an (H, W) label or boolean mask to ``size`` = (width, height).

    Output values are a subset of the input values and the dtype is kept (bool, uint8, int64, ...),
    so class ids and binary masks survive exactly; the paper resizes its masks this way to keep
    sharp boundaries.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"expected an (H, W) mask, got shape {mask.shape}")
    width, height = size
    if mask.shape == (height, width):
        return mask
    rows = nearest_indices(mask.shape[0], height)
    cols = nearest_indices(mask.shape[1], width)
    return mask[rows[:, None], cols[None, :]]


def stored_rgb(frame: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """A camera frame as dataset conversion stores it: ViNT's 4:3 centre crop, then PIL's resize to
    ``size`` = (width, height). An already cropped frame is left uncropped (the crop is idempotent)."""
    return np.ascontiguousarray(resize_rgb(center_crop_to_aspect(frame), size))


def stored_mask(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """An (H, W) traversability mask (nonzero = traversable) of a camera frame or of its 4:3 crop, as
    conversion stores it: cropped like the frame, then nearest-resized to ``size``; bool."""
    return resize_mask_nearest(center_crop_to_aspect(np.asarray(mask)) != 0, size)


# ROS image messages (duck-typed: the ROS 2 node's rclpy messages and rosbags' deserialized ones).
RAW_ENCODINGS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}


def message_bytes(data) -> np.ndarray:
    """A message's ``data`` (bytes, bytearray, array.array('B'), memoryview or list) as uint8."""
    try:
        return np.frombuffer(memoryview(data), dtype=np.uint8)
    except TypeError:
        return np.asarray(data, dtype=np.uint8)


def raw_image_to_rgb(msg) -> np.ndarray:
    """``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8, mono8; rows padded to ``step``) -> (H, W, 3) uint8 RGB."""
    encoding = str(msg.encoding).lower()
    if encoding not in RAW_ENCODINGS:
        raise ValueError(f"unsupported image encoding '{msg.encoding}'; supported: {sorted(RAW_ENCODINGS)}")
    channels = RAW_ENCODINGS[encoding]
    height, width = int(msg.height), int(msg.width)
    step = int(getattr(msg, "step", 0) or width * channels)
    data = message_bytes(msg.data)
    if step < width * channels or data.size < step * height:
        raise ValueError(
            f"image data has {data.size} bytes and step {step}; a {width}x{height} {encoding} image needs "
            f"step >= {width * channels} and {step * height} bytes"
        )
    pixels = (
        data[: step * height].reshape(height, step)[:, : width * channels].reshape(height, width, channels)
    )
    if encoding == "mono8":
        return np.repeat(pixels, 3, axis=-1)
    if encoding.startswith("bgr"):
        pixels = pixels[..., 2::-1]
    return np.ascontiguousarray(pixels[..., :3])
