"""Named presets for the paper's three robots (Appendix, Table "Robot-specific camera and platform
parameters"), used where a command needs robot facts: ``safernav-convert bags --robot``,
``safernav-topomap --robot``, the ROS 2 node's ``robot`` parameter, and the simulator's robots
(``sim/camera.py`` builds its cameras and footprints from these numbers).

What comes from the paper: the camera (field of view, published resolution, projection), the
camera height and offset, the footprint, and the motion limits all robots share (0.2 m/s,
0.8 rad/s, §5). What does
not: the topic names, which depend on the drivers a robot runs; they are the usual defaults of those
drivers, so check a recording with ``safernav-convert bags --list-topics BAG`` and pass
``--image-topic`` / ``--odom-topic`` where they differ.

Camera handling is the same for every preset, ViNT's: a centred crop to 4:3
(:func:`lerobot_safernav.image_ops.center_crop_to_aspect`), then a resize to the policy's 85x64. A 16:9
RoboMaster frame (640x360) loses a quarter of its width (480x360 kept, about 104 of its 120 degrees
for a pinhole lens); a 16:10 TurtleBot4 frame (320x200) keeps 266x200 (about 55 of 69.4 degrees);
the LoCoBot's 320x240 fisheye frame is already 4:3 and keeps all 170 degrees (no undistortion: ViNT and
HuRoN train on fisheye frames as they are).
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot_safernav.deploy import navigation
from lerobot_safernav.image_ops import center_crop_box


@dataclass(frozen=True)
class RobotPreset:
    name: str
    image_topic: str
    odom_topic: str
    published_resolution: tuple[int, int]  # (width, height) of the camera topic's frames
    hfov_deg: float
    projection: str  # "pinhole" or "fisheye"
    camera_height_m: float
    camera_x_offset_m: float  # camera ahead (+) or behind (-) the robot's centre
    size_m: tuple[float, float, float]  # footprint length (x), width (y), height
    cmd_vel_topic: str = "/cmd_vel"
    max_v: float = navigation.DEFAULT_MAX_V  # m/s, the paper's shared limit
    max_w: float = navigation.DEFAULT_MAX_W  # rad/s

    def crop_box(self) -> tuple[int, int, int, int]:
        """(top, left, height, width) of ViNT's 4:3 centre crop of this camera's frames."""
        width, height = self.published_resolution
        return center_crop_box(height, width)


ROBOT_PRESETS: dict[str, RobotPreset] = {
    "robomaster": RobotPreset(
        "robomaster",
        image_topic="/camera/image_color/compressed",  # robomaster_ros
        odom_topic="/odom",
        published_resolution=(640, 360),
        hfov_deg=120.0,
        projection="pinhole",
        camera_height_m=0.240,
        camera_x_offset_m=0.070,
        size_m=(0.320, 0.240, 0.270),
    ),
    "turtlebot4": RobotPreset(
        "turtlebot4",
        image_topic="/camera/color/image_raw",  # realsense2_camera (the paper's D435)
        odom_topic="/odom",
        published_resolution=(320, 200),
        hfov_deg=69.4,
        projection="pinhole",
        camera_height_m=0.245,
        camera_x_offset_m=-0.060,
        size_m=(0.341, 0.339, 0.351),
    ),
    "locobot": RobotPreset(
        "locobot",
        image_topic="/usb_cam/image_raw",  # usb_cam, ViNT's deployment default
        odom_topic="/odom",
        published_resolution=(320, 240),
        hfov_deg=170.0,
        projection="fisheye",
        camera_height_m=0.340,
        camera_x_offset_m=0.010,
        size_m=(0.341, 0.339, 0.350),
    ),
}


def robot_preset(name: str) -> RobotPreset:
    if name not in ROBOT_PRESETS:
        raise ValueError(f"unknown robot '{name}'; presets: {sorted(ROBOT_PRESETS)}")
    return ROBOT_PRESETS[name]
