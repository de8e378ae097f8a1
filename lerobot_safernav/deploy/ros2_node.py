"""A thin ROS 2 (``rclpy``) adapter around :class:`~lerobot_safernav.deploy.navigator.Navigator`.

Camera topic in (``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage``), ``geometry_msgs/Twist``
on ``cmd_vel`` out, ``std_msgs/Bool`` on the reached-goal topic. Each camera message goes to
``Navigator.step`` (which only runs the model at the training frame interval); a timer at
``control_rate_hz`` (ViNT's pd_controller RATE, 9 Hz) publishes ``Navigator.command_at(now)``, so
the robot stops when frames or waypoints stop coming (``waypoint_timeout_s``). Times come from the
node's clock (``use_sim_time`` makes it follow ``/clock``). On SIGINT or SIGTERM it publishes a zero
Twist while its context is still valid, waits (bounded) for the subscribers' acknowledgement, and
:func:`main` returns (exit 0).

``rclpy`` is imported only inside :func:`main` / :func:`create_node`; the message conversions are
plain functions on duck-typed messages, tested without ROS.

Run (with the ``ros2`` extra, ``pip install 'lerobot_policy_safernav[ros2]'``: ROS 2 Jazzy's rclpy and
messages as wheels, no ROS installation; or in a sourced ROS 2 environment with this package installed)::

    python -m lerobot_safernav.deploy.ros2_node --ros-args -p policy_path:=CKPT -p topomap_dir:=TOPOMAP \\
        -p segmenter:=segformer:/models/segformer-b0-ade -p image_topic:=/camera/image_raw/compressed
"""

from __future__ import annotations

import contextlib
import dataclasses
import signal
from dataclasses import dataclass
from typing import Any

import numpy as np

from lerobot_safernav.deploy import navigation
from lerobot_safernav.image_ops import message_bytes, raw_image_to_rgb  # noqa: F401 (re-exported)


def compressed_image_to_rgb(msg) -> np.ndarray:
    """``sensor_msgs/CompressedImage`` (jpeg or png) -> (H, W, 3) uint8 RGB via ``cv2.imdecode``."""
    import cv2

    image = cv2.imdecode(message_bytes(msg.data), cv2.IMREAD_COLOR)  # always BGR order
    if image is None:
        raise ValueError(
            f"could not decode a compressed image (format '{getattr(msg, 'format', '?')}', {len(msg.data)} bytes)"
        )
    return np.ascontiguousarray(image[..., ::-1])


def image_msg_to_rgb(msg) -> np.ndarray:
    """Either image message type -> (H, W, 3) uint8 RGB: raw images have ``encoding``, compressed ones ``format``."""
    if hasattr(msg, "encoding"):
        return raw_image_to_rgb(msg)
    if hasattr(msg, "format"):
        return compressed_image_to_rgb(msg)
    raise TypeError(f"{type(msg).__name__} is neither a sensor_msgs/Image nor a sensor_msgs/CompressedImage")


def stamp_to_seconds(stamp) -> float:
    """``builtin_interfaces/Time`` (sec, nanosec) -> seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def twist_from_command(cmd, twist_type=None):
    """A :class:`Command` -> ``geometry_msgs/Twist`` (when ``twist_type`` is given) or the same as a
    dict: linear.x = v, angular.z = w, everything else 0."""
    v, w = float(cmd.v), float(cmd.w)
    if twist_type is None:
        return {"linear": {"x": v, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": w}}
    msg = twist_type()
    msg.linear.x, msg.linear.y, msg.linear.z = v, 0.0, 0.0
    msg.angular.x, msg.angular.y, msg.angular.z = 0.0, 0.0, w
    return msg


@dataclass
class NodeParameters:
    """The node's ROS parameters (each field is declared with this default)."""

    policy_path: str = ""
    topomap_dir: str = ""
    robot: str = ""
    """A preset of ``lerobot_safernav.robots`` (robomaster, turtlebot4, locobot): the defaults of the
    camera and cmd_vel topics and the speed limits; parameters given explicitly still win."""
    segmenter: str = ""
    """``make_segmenter`` spec, e.g. 'oneformer:/models/oneformer_ade20k_swin_tiny'; required for safernav."""
    image_topic: str = "/usb_cam/image_raw"  # ViNT's IMAGE_TOPIC
    cmd_vel_topic: str = "/cmd_vel"
    reached_goal_topic: str = "/topoplan/reached_goal"  # ViNT's REACHED_GOAL_TOPIC
    compressed: bool = False
    """Subscribe to sensor_msgs/CompressedImage; also implied by a topic ending in '/compressed'."""
    goal_node: int = -1
    radius: int = -1
    """Nodes searched on each side of the localization; < 0: the policy's saved ``localization_radius``."""
    close_threshold: float = -1.0
    """< 0: the policy's saved ``close_threshold``."""
    waypoint_index: int = -1
    """Waypoint the PD controller steers to; < 0: the policy's saved ``waypoint_index`` (ROS parameters
    are typed, so "unset" is a negative value)."""
    max_v: float = navigation.DEFAULT_MAX_V
    max_w: float = navigation.DEFAULT_MAX_W
    waypoint_timeout_s: float = navigation.DEFAULT_WAYPOINT_TIMEOUT_S
    max_mask_age_frames: int = 2
    control_rate_hz: float = 9.0  # ViNT pd_controller.py RATE
    encoder_backend: str = "channels_last"
    """'onnxruntime' on a CPU robot: the faster step there (bench/bench_deploy.py)."""
    camera_fps: float = 0.0
    """The camera's rate; > 0: frames the node had no time for are counted and logged."""
    overrun: str = "drop"
    """A step over max_step_s: 'drop' (log it, go on with the newest frame) or 'stop' the robot."""
    max_step_s: float = 0.0
    """Compute budget of a step; 0: one decision period."""
    device: str = ""
    """Policy and segmenter device ('' = the policy's configured device)."""

    @property
    def uses_compressed_images(self) -> bool:
        return self.compressed or self.image_topic.rstrip("/").endswith("/compressed")

    def navigator_config(self):
        from lerobot_safernav.deploy.commands import NavigatorConfig

        return NavigatorConfig(
            waypoint_index=None if self.waypoint_index < 0 else self.waypoint_index,
            close_threshold=None if self.close_threshold < 0 else self.close_threshold,
            radius=None if self.radius < 0 else self.radius,
            goal_node=self.goal_node,
            max_v=self.max_v,
            max_w=self.max_w,
            waypoint_timeout_s=self.waypoint_timeout_s,
            max_mask_age_frames=self.max_mask_age_frames,
            encoder_backend=self.encoder_backend,
            camera_fps=self.camera_fps or None,
            overrun=self.overrun,
            max_step_s=self.max_step_s or None,
        )

    def with_robot(self, name: str) -> NodeParameters:
        """These parameters with a robot preset's topics and limits."""
        from lerobot_safernav.robots import robot_preset

        preset = robot_preset(name)
        return dataclasses.replace(
            self,
            robot=name,
            image_topic=preset.image_topic,
            cmd_vel_topic=preset.cmd_vel_topic,
            max_v=preset.max_v,
            max_w=preset.max_w,
        )

    @classmethod
    def from_mapping(cls, values: dict[str, Any]) -> NodeParameters:
        """Parameters from a mapping; with ``robot``, the preset fills what the mapping leaves out."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise ValueError(f"unknown node parameters {unknown}; known: {sorted(names)}")
        base = cls().with_robot(values["robot"]) if values.get("robot") else cls()
        return dataclasses.replace(base, **values)


def on_camera_message(navigator, msg, now: float):
    """What the node does with a camera message received at ``now`` seconds: the frame through
    ``Navigator.step``; returns its :class:`Command`."""
    return navigator.step(image_msg_to_rgb(msg), now)


def build_navigator(params: NodeParameters):
    """Load the policy, topomap and segmenter named by ``params``."""
    from lerobot_safernav.deploy.navigator import Navigator
    from lerobot_safernav.deploy.replay import load_policy

    if not params.policy_path or not params.topomap_dir:
        raise ValueError("parameters 'policy_path' and 'topomap_dir' are required")
    policy = load_policy(params.policy_path)
    if params.device:
        policy.config.device = params.device
        policy.to(params.device)
    segmenter = None
    if params.segmenter:
        from lerobot_safernav.segmentation.segmenters import make_segmenter

        segmenter = make_segmenter(params.segmenter, device=params.device or None, batch_size=1)
    elif policy.config.uses_masks:
        raise ValueError("a safernav policy needs traversability masks: set the 'segmenter' parameter")
    return Navigator(
        policy,
        navigation.Topomap.from_folder(params.topomap_dir),
        segmenter,
        config=params.navigator_config(),
    )


def _require_rclpy():
    try:
        import rclpy  # noqa: F401
    except ImportError as err:
        raise ImportError(
            "the ROS 2 node needs rclpy, which is not importable here; install the ros2 extra "
            "(`pip install 'lerobot_policy_safernav[ros2]'`: ROS 2 Jazzy as wheels) or source a ROS 2 "
            "installation (e.g. `source /opt/ros/jazzy/setup.bash`) in the environment that has lerobot_safernav"
        ) from err


def create_node(params: NodeParameters | None = None, navigator=None):
    """Build the rclpy node (rclpy must be initialised). Parameters come from ROS, over ``params``."""
    _require_rclpy()
    from geometry_msgs.msg import Twist
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CompressedImage, Image
    from std_msgs.msg import Bool

    defaults = params or NodeParameters()

    class SaferNavNode(Node):
        def __init__(self):
            super().__init__("safernav_navigator")
            robot = self.declare_parameter("robot", defaults.robot).value
            base = defaults.with_robot(robot) if robot else defaults  # the preset's values as defaults
            values = {"robot": robot}
            for f in dataclasses.fields(NodeParameters):
                if f.name != "robot":
                    values[f.name] = self.declare_parameter(f.name, getattr(base, f.name)).value
            self.params = NodeParameters.from_mapping(values)
            self.navigator = navigator or build_navigator(self.params)
            self.cmd_pub = self.create_publisher(Twist, self.params.cmd_vel_topic, 1)
            self.goal_pub = self.create_publisher(Bool, self.params.reached_goal_topic, 1)
            msg_type = CompressedImage if self.params.uses_compressed_images else Image
            self.create_subscription(
                msg_type, self.params.image_topic, self.on_image, qos_profile_sensor_data
            )
            self.create_timer(1.0 / self.params.control_rate_hz, self.on_timer)
            self.get_logger().info(
                f"navigating over {len(self.navigator.topomap)} nodes, camera {self.params.image_topic}"
            )

        def now(self) -> float:
            return self.get_clock().now().nanoseconds * 1e-9

        def on_image(self, msg) -> None:
            cmd = on_camera_message(self.navigator, msg, self.now())
            if cmd.stepped:
                self.get_logger().debug(
                    f"node {cmd.closest_node} v={cmd.v:.2f} w={cmd.w:.2f} gamma={cmd.gamma} stop={cmd.stopped_reason}"
                )

        def on_timer(self) -> None:
            cmd = self.navigator.command_at(self.now())
            self.cmd_pub.publish(twist_from_command(cmd, Twist))
            self.goal_pub.publish(Bool(data=bool(cmd.reached_goal)))

    return SaferNavNode()


STOP_SIGNALS = ("SIGINT", "SIGTERM")
SPIN_TIMEOUT_S = 0.1
"""How long one executor wait lasts: a stop signal is acted on within about this time."""
STOP_ACK_TIMEOUT_S = 1.0
"""How long the node waits, at exit, for the cmd_vel subscribers to acknowledge the stop Twist."""


@contextlib.contextmanager
def signals_recorded(names=STOP_SIGNALS):
    """While active, the signals ``names`` only append their name to the yielded list (the previous
    handlers come back on exit).

    rclpy's own SIGINT handler shuts the context down before any ``finally`` runs, after which nothing
    can be published; the node runs with ``rclpy.init(signal_handler_options=SignalHandlerOptions.NO)``
    and these handlers instead, so its context is still valid when it sends the stop command."""
    received: list[str] = []

    def record(signum, _frame):
        received.append(signal.Signals(signum).name)

    previous = {name: signal.signal(getattr(signal, name), record) for name in names}
    try:
        yield received
    finally:
        for name, handler in previous.items():
            signal.signal(getattr(signal, name), handler)


def spin_until(node, received: list[str], timeout_sec: float = SPIN_TIMEOUT_S) -> str:
    """Spin ``node`` until ``received`` (see :func:`signals_recorded`) holds a signal or rclpy stops;
    returns the first signal's name ('shutdown' if rclpy stopped). Each wait is bounded by
    ``timeout_sec``, so a signal is acted on even when no message comes."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not received and rclpy.ok():
            executor.spin_once(timeout_sec=timeout_sec)
    finally:
        executor.remove_node(node)
        executor.shutdown(timeout_sec=timeout_sec)
    return received[0] if received else "shutdown"


def publish_stop(node, ack_timeout_s: float = STOP_ACK_TIMEOUT_S) -> bool:
    """Publish a zero Twist on the node's cmd_vel and wait (bounded) until the reliable subscribers
    acknowledge it; returns whether they all did."""
    from geometry_msgs.msg import Twist
    from rclpy.duration import Duration

    node.cmd_pub.publish(Twist())
    return node.cmd_pub.wait_for_all_acked(Duration(nanoseconds=int(ack_timeout_s * 1e9)))


def main(argv=None) -> None:
    """Run the node until SIGINT or SIGTERM, then leave the robot stopped (a zero Twist) and return."""
    _require_rclpy()
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        with signals_recorded() as received:
            node = create_node()  # a signal while the policy loads: no spin, straight to the stop
            reason = spin_until(node, received)
            acked = publish_stop(node)
        node.get_logger().info(
            f"{reason}: published a zero Twist on {node.params.cmd_vel_topic}"
            + ("" if acked else f" (not acknowledged by every subscriber within {STOP_ACK_TIMEOUT_S} s)")
        )
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
