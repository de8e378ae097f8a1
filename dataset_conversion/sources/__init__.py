"""Readers for the three on-disk formats HuRoN/SACSoN comes in, one module each.

Every source implements :class:`~dataset_conversion.sources.base.DataSource` (``base``, which also
holds the shared types: :class:`SourceItem`, :class:`RawEpisode`, :class:`Issue`, :class:`SourceError`):
it lists its *items* (the unit of splitting, sharding and resuming: a trajectory folder, a bag file,
an episode) in a deterministic order, and loads one item into :class:`RawEpisode` trajectories
(poses, timestamps when known, and a lazy frame reader) plus the :class:`Issue` list of what was
wrong with it. A problem that makes a whole item unusable (no poses, a NaN pose, a damaged bag)
raises :class:`SourceError` naming the file at fault; the conversion records it and skips the item.
What happens next is the same for every source (``pipeline``): the trajectory is cut wherever the
robot does not move forward (``--keep-backward`` turns it off) - a raw bag exactly as ViNT's
``process_bags.py`` cuts it (:func:`vint_filter_backwards`), a trajectory that is already one (ViNT
folder, LeRobotDataset episode) into its forward runs, both ends kept (:func:`forward_segments`,
which leaves a ViNT-processed folder whole, as ViNT trains on it) - and a frame that cannot be decoded is dropped alone - the
trajectory is split there, as at any gap in the data - with each dropped frame counted, per input,
in the summary and the manifest.

1. :class:`VintTrajectorySource` (``vint_folders``) - ViNT-processed folders
   ``<root>/<traj>/{0..T-1}.jpg`` plus ``traj_data.pkl`` (``{"position": (T, 2), "yaw": (T,)}``),
   optionally with ViNT's ``data_splits/<name>/{train,test}/traj_names.txt``. Frame keys: ``<traj>/<i>``.
2. :class:`RosBagSource` (``ros_bags``) - raw ROS 1 and ROS 2 (sqlite3, MCAP) bags read with the pure-Python
   ``rosbags`` library: ``/fisheye_image/compressed`` (``sensor_msgs/CompressedImage``) and
   ``/odometry`` (``nav_msgs/Odometry``), synchronised and resampled as ViNT's ``process_bags.py``
   does (zero-order hold at 4 Hz on bag record times; the steps alternate as the messages fall, e.g.
   0.2/0.3 s, and the manifest records them). Episodes are named ``<bag stem>_<k>`` (k-th forward
   segment) and frame keys are ``<bag stem>_<k>/<i>``, the names ``process_bags.py`` gives its
   output folders.
3. :class:`LeRobotDatasetSource` (``lerobot_dataset``) - an existing LeRobotDataset v3 (e.g. a
   local copy of the Hub's ``lerobot/berkeley_gnm_sac_son``); the image key and the pose fields are
   options, frames are resampled to the policy's frame rate on a fixed time grid, taking the source
   frame nearest in time to each grid point (:func:`fixed_grid_indices`). Frame keys:
   ``episode_<index:06d>/<source frame_index>``.

A new source is a module here with a class deriving from :class:`SourceDefaults` that implements
:class:`DataSource`, re-exported below, plus its ``safernav-convert`` subcommand in ``cli``.
Every public name is importable from this package.
"""

from dataset_conversion.sources.base import (
    CAUSES,
    FORWARD_EPS_M,
    MOTION_CUTS,
    VINT_SAMPLE_RATE_HZ,
    DataSource,
    Issue,
    RawEpisode,
    SourceDefaults,
    SourceError,
    SourceItem,
    check_poses,
    decode_rgb,
    first_non_finite,
    forward_segments,
    read_rgb_file,
    vint_filter_backwards,
    without_object_reprs,
)
from dataset_conversion.sources.lerobot_dataset import FieldSpec, LeRobotDatasetSource, fixed_grid_indices
from dataset_conversion.sources.ros_bags import (
    SACSON_IMAGE_TOPIC,
    SACSON_ODOM_TOPIC,
    RosBagSource,
    quaternion_to_yaw,
    zero_order_hold_samples,
)
from dataset_conversion.sources.vint_folders import (
    TRAJ_DATA_FILE,
    VintTrajectorySource,
    read_vint_data_splits,
)

__all__ = [
    "CAUSES",
    "FORWARD_EPS_M",
    "MOTION_CUTS",
    "SACSON_IMAGE_TOPIC",
    "SACSON_ODOM_TOPIC",
    "TRAJ_DATA_FILE",
    "VINT_SAMPLE_RATE_HZ",
    "DataSource",
    "FieldSpec",
    "Issue",
    "LeRobotDatasetSource",
    "RawEpisode",
    "RosBagSource",
    "SourceDefaults",
    "SourceError",
    "SourceItem",
    "VintTrajectorySource",
    "check_poses",
    "decode_rgb",
    "first_non_finite",
    "fixed_grid_indices",
    "forward_segments",
    "quaternion_to_yaw",
    "read_rgb_file",
    "read_vint_data_splits",
    "vint_filter_backwards",
    "without_object_reprs",
    "zero_order_hold_samples",
]
