"""A small headless corridor simulator for SAFER-Nav (numpy only).

* :mod:`.world`: boxes (walls, obstacles, a moving robot) and the corridor layouts of the paper
  (TE, CY, its dynamic scenarios) plus randomized training corridors;
* :mod:`.camera`: pinhole / equidistant-fisheye cameras and the three robots of the paper;
* :mod:`.render`: the raycaster (RGB, exact traversability mask, depth, object ids);
* :mod:`.robot`: differential-drive kinematics, footprint collisions, collision-onset counting;
* :mod:`.expert`: A* + pure-pursuit expert on the known map;
* :mod:`.datagen`: expert episodes written as a SAFER-Nav LeRobotDataset;
* :mod:`.preview` (matplotlib), :mod:`.cli` (``safernav-sim``).
"""

from .camera import ROBOTS, CameraModel, RobotSpec, get_robot
from .dynamic import DynamicObstacle
from .expert import ExpertRollout, PurePursuit, run_expert
from .layouts import Layout, cy_layout, make_layout, random_layout, te_layout
from .planning import plan_path
from .render import Frame, Renderer, render_frame
from .robot import CollisionCounter, DiffDriveRobot, StepResult
from .scene import World

__all__ = [
    "ROBOTS",
    "CameraModel",
    "CollisionCounter",
    "DiffDriveRobot",
    "DynamicObstacle",
    "ExpertRollout",
    "Frame",
    "Layout",
    "PurePursuit",
    "Renderer",
    "RobotSpec",
    "StepResult",
    "World",
    "cy_layout",
    "get_robot",
    "make_layout",
    "plan_path",
    "random_layout",
    "render_frame",
    "run_expert",
    "te_layout",
]
