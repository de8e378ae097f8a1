"""Real-time deployment of ``safernav`` and ``vint`` policies (paper §4.7).

* :class:`Navigator` (``navigator.py``; its config and commands in ``commands.py``): camera frame in, (v, w) out, no ROS needed; online
  segmentation or caller-supplied masks, a context buffer at the training interval, incremental
  encoding, blending, topomap localization, ViNT's PD controller and the stop rules.
* ``preprocess.py``: camera frames -> network inputs by the training frames' path (conversion's
  crop and resize to the stored size, then the policy's processor step).
* ``encoder_cache.py``: per-frame token caches and the batched candidate evaluation (a backend of
  the policy's inference), with the naive full recompute it must equal.
* ``realtime.py``: dropped-frame and late-step accounting, and a replay at the camera's rate
  against the wall clock (``safernav-replay --realtime``).
* ``replay.py`` (drawing in ``replay_drawing.py``): a recorded image folder or LeRobotDataset episode -> annotated PNGs and a path plot.
* ``ros2_node.py``: a thin ``rclpy`` adapter; importing this package never imports ``rclpy``.
"""

from lerobot_safernav.deploy.commands import Command, NavigatorConfig
from lerobot_safernav.deploy.encoder_cache import IncrementalEncoder, full_recompute
from lerobot_safernav.deploy.navigator import Navigator
from lerobot_safernav.deploy.preprocess import FramePreprocessor, stored_observation
from lerobot_safernav.deploy.replay import RecordedEpisode, read_dataset_episode, read_image_folder, replay

__all__ = [
    "Command",
    "FramePreprocessor",
    "IncrementalEncoder",
    "Navigator",
    "NavigatorConfig",
    "full_recompute",
    "read_dataset_episode",
    "read_image_folder",
    "RecordedEpisode",
    "replay",
    "stored_observation",
]
