"""The ROS 2 node as a process over DDS (ROS 2 Jazzy's rclpy wheels, the ``ros2`` extra): JPEG frames
in, ``/cmd_vel`` and the reached-goal topic out, a stop when frames go stale, and a zero Twist
delivered on SIGINT and SIGTERM before exit 0.

Each test runs on its own random ``ROS_DOMAIN_ID`` with discovery kept on the loopback
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, and ``ROS_LOCALHOST_ONLY`` for older distributions), a
tiny random-init ``gnm`` policy saved by the test and a 60-node topomap the robot cannot reach the
end of within the test (radius 1, no "close" advance), so the goal topic stays False throughout.
"""

import os
import random
import signal
import subprocess
import sys
import threading
import time

import cv2
import numpy as np
import pytest
from PIL import Image

rclpy = pytest.importorskip("rclpy", reason="rclpy not installed: pip install -e '.[ros2]'")

from geometry_msgs.msg import Twist  # noqa: E402 (after the importorskip)
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import CompressedImage  # noqa: E402
from std_msgs.msg import Bool  # noqa: E402

from lerobot_safernav.testing.random_policy import random_policy  # noqa: E402

pytestmark = pytest.mark.slow

IMAGE_TOPIC = "/cam/image/compressed"
GOAL_TOPIC = "/topoplan/reached_goal"
CAMERA_HZ = 4.0
# the node imports torch and LeRobot and loads the policy: minutes beside busy processes
STARTUP_TIMEOUT_S = 180.0
STALE_TIMEOUT_S = 1.0  # the node's waypoint_timeout_s
EXIT_TIMEOUT_S = 15.0


@pytest.fixture(scope="module")
def node_files(tmp_path_factory):
    """A tiny random-init gnm policy folder (seed 1 drives forward: v > 0 on these frames) and a
    topomap folder of 60 small frames."""
    root = tmp_path_factory.mktemp("ros2_node")
    random_policy("gnm", seed=1, image_encoder="conv4").save_pretrained(root / "policy")
    rng = np.random.default_rng(0)
    (root / "topomap").mkdir()
    for i in range(60):
        Image.fromarray(rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)).save(root / "topomap" / f"{i}.png")
    return root


def node_command(files) -> list[str]:
    return [
        sys.executable,
        "-m",
        "lerobot_safernav.deploy.ros2_node",
        "--ros-args",
        "-p",
        f"policy_path:={files / 'policy'}",
        "-p",
        f"topomap_dir:={files / 'topomap'}",
        "-p",
        f"image_topic:={IMAGE_TOPIC}",
        "-p",
        "radius:=1",
        "-p",
        "close_threshold:=-1000000.0",
        "-p",
        f"waypoint_timeout_s:={STALE_TIMEOUT_S}",
    ]


@pytest.fixture(scope="module")
def running_nodes(node_files):
    """One node process per stop signal, each with its robot on a DDS domain of its own (random, on the
    loopback only), all launched at once so their start-up (imports, policy load) overlaps; the robots
    send frames from the start."""
    domains = random.SystemRandom().sample(range(1, 101), 2)
    runs = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        mp.setenv("ROS_LOCALHOST_ONLY", "1")
        mp.setenv("HF_HUB_OFFLINE", "1")
        try:
            for stop_signal, domain in zip((signal.SIGINT, signal.SIGTERM), domains):
                log = node_files / f"node_{stop_signal.name}.log"
                with open(log, "w") as out:
                    process = subprocess.Popen(
                        node_command(node_files),
                        env={**os.environ, "ROS_DOMAIN_ID": str(domain)},
                        stdout=out,
                        stderr=subprocess.STDOUT,
                    )
                runs[stop_signal] = (Robot(domain), process, log)
                runs[stop_signal][0].sending.set()
            yield runs
        finally:
            for robot, process, _ in runs.values():
                if process.poll() is None:
                    process.kill()
                    process.wait(timeout=10)
                robot.close()


class Robot:
    """The rest of the robot, in the test process: a camera publishing JPEG frames at 4 Hz while
    ``sending`` is set, and subscribers recording every Twist (time, v, w) and reached-goal Bool."""

    def __init__(self, domain: int):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("safernav_test_robot", context=self.context)
        self.lock = threading.Lock()
        self.twists: list[tuple[float, float, float]] = []
        self.goals: list[bool] = []
        self.sending = threading.Event()
        self.frames_sent = 0
        rng = np.random.default_rng(1)
        self.jpegs = [
            cv2.imencode(".jpg", rng.integers(0, 256, (120, 160, 3), dtype=np.uint8))[1].tobytes()
            for _ in range(8)
        ]
        self.camera = self.node.create_publisher(CompressedImage, IMAGE_TOPIC, qos_profile_sensor_data)
        self.node.create_subscription(Twist, "/cmd_vel", self.on_twist, 10)
        self.node.create_subscription(Bool, GOAL_TOPIC, self.on_goal, 10)
        self.node.create_timer(1.0 / CAMERA_HZ, self.on_camera)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def on_twist(self, msg):
        with self.lock:
            self.twists.append((time.monotonic(), msg.linear.x, msg.angular.z))
            extra = (msg.linear.y, msg.linear.z, msg.angular.x, msg.angular.y)
            assert extra == (0.0, 0.0, 0.0, 0.0), extra

    def on_goal(self, msg):
        with self.lock:
            self.goals.append(bool(msg.data))

    def on_camera(self):
        if self.sending.is_set():
            msg = CompressedImage(format="jpeg", data=self.jpegs[self.frames_sent % len(self.jpegs)])
            msg.header.stamp = self.node.get_clock().now().to_msg()
            self.camera.publish(msg)
            self.frames_sent += 1

    def twists_since(self, start: float) -> list[tuple[float, float, float]]:
        with self.lock:
            return [t for t in self.twists if t[0] >= start]

    def wait_for(self, predicate, timeout_s: float, what: str, process=None):
        """Poll ``predicate()`` until true; fail after ``timeout_s`` (or when the node process died)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return
            if process is not None and process.poll() is not None:
                pytest.fail(f"the node exited with {process.returncode} while waiting for {what}")
            time.sleep(0.05)
        pytest.fail(f"no {what} within {timeout_s} s")

    def close(self):
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=5.0)


def moving(twist) -> bool:
    return twist[1] > 0.0


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_node_drives_on_frames_stops_when_they_stop_and_on_a_signal_exits_0_stopped(
    running_nodes, stop_signal
):
    robot, process, log = running_nodes[stop_signal]
    # Frames in -> the node moves the robot, at about its 9 Hz control rate.
    robot.wait_for(
        lambda: sum(map(moving, robot.twists_since(0.0))) >= 1, STARTUP_TIMEOUT_S, "moving Twist", process
    )
    start = time.monotonic()
    robot.wait_for(lambda: time.monotonic() - start >= 3.0, 4.0, "3 s of driving", process)
    driving = robot.twists_since(start)
    assert sum(map(moving, driving)) >= 10, driving  # 27 at 9 Hz; loose: the machine is shared
    v = np.array([t[1] for t in driving])
    w = np.array([t[2] for t in driving])
    assert np.isfinite(v).all() and np.isfinite(w).all()
    assert (v >= 0).all() and (v <= 0.2 + 1e-9).all() and (np.abs(w) <= 0.8 + 1e-9).all()  # the limits
    with robot.lock:
        goals = list(robot.goals)
    assert len(goals) >= 10 and not any(goals), goals  # published with every Twist; never reached

    # Frames stop -> a zero Twist once the waypoints are older than waypoint_timeout_s.
    robot.sending.clear()
    stop = time.monotonic()
    robot.wait_for(
        lambda: any(t[1:] == (0.0, 0.0) for t in robot.twists_since(stop + STALE_TIMEOUT_S - 0.3)),
        STALE_TIMEOUT_S + 3.0,
        "zero Twist after the frames stopped",
        process,
    )

    # Frames again -> moving again; then the signal while it moves.
    robot.sending.set()
    again = time.monotonic()
    robot.wait_for(lambda: any(map(moving, robot.twists_since(again))), 10.0, "moving again", process)
    process.send_signal(stop_signal)
    try:
        returncode = process.wait(timeout=EXIT_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the node did not exit within {EXIT_TIMEOUT_S} s of {stop_signal.name}")
    robot.sending.clear()
    time.sleep(0.5)  # anything still in flight arrives (the node waited for the stop's acknowledgement)
    assert returncode == 0, log.read_text()[-3000:]
    last = robot.twists_since(again)[-1]
    assert last[1:] == (0.0, 0.0), (last, robot.twists_since(again)[-5:])
    assert f"{stop_signal.name}: published a zero Twist on /cmd_vel" in log.read_text()
