"""A test-side ROS node that watches and drives the cell over DDS, with deadlines everywhere.

It spins in a background thread; tests read the latest messages and wait for conditions with
``wait_for`` (polling with a deadline, never a fixed sleep).
"""

from __future__ import annotations

import threading
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger
from trajectory_msgs.msg import JointTrajectory

from cell_core.msg_to_numpy import time_to_seconds

QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class GraphProbe:
    def __init__(self, context, name: str = "test_probe"):
        self.node = rclpy.create_node(name, context=context)
        self.lock = threading.Lock()
        self.joint_states: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.latest: dict = {}
        self.diagnostics: list[DiagnosticArray] = []
        sub = self.node.create_subscription
        # Deep history: a busy test process must not drop joint states it times motions by.
        sub(JointState, "joint_states", self._on_joint_state,
            QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        sub(DiagnosticArray, "/diagnostics", self._on_diagnostics, QOS)
        sub(Bool, "gripper/vacuum", lambda m: self._keep("vacuum", m), QOS)
        sub(PoseArray, "sim/objects", lambda m: self._keep("objects", m), QOS)
        sub(DiagnosticStatus, "sim/scene_summary", lambda m: self._keep("summary", m), QOS)
        self.trajectory_pub = self.node.create_publisher(
            JointTrajectory, "arm_controller/joint_trajectory", QOS)
        self.estop_pub = self.node.create_publisher(Bool, "estop", QOS)
        self.suction_client = self.node.create_client(SetBool, "gripper/set_suction")
        self.reset_client = self.node.create_client(Trigger, "sim/reset")
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._running = True
        self._thread.start()

    def _spin(self):
        while self._running:
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - context shut down under us at the end
                return

    def _keep(self, key, msg):
        with self.lock:
            self.latest[key] = msg

    @property
    def clock_s(self) -> float:
        """Latest sim time seen, from joint state stamps (busy /clock would starve others)."""
        state = self.last_joint_state()
        return state[0] if state else 0.0

    def _on_joint_state(self, msg):
        with self.lock:
            self.joint_states.append((time_to_seconds(msg.header.stamp),
                                      np.array(msg.position), np.array(msg.velocity)))
            if len(self.joint_states) > 20000:
                del self.joint_states[:10000]

    def _on_diagnostics(self, msg):
        with self.lock:
            self.diagnostics.append(msg)
            del self.diagnostics[:-50]

    def subscribe(self, msg_type, topic: str, key: str, qos=QOS):
        self.node.create_subscription(msg_type, topic, lambda m: self._keep(key, m), qos)

    def subscribe_camera(self, camera: str):
        self.subscribe(Image, f"{camera}/color/image_raw", f"{camera}/color")
        self.subscribe(Image, f"{camera}/aligned_depth_to_color/image_raw", f"{camera}/depth")
        self.subscribe(CameraInfo, f"{camera}/color/camera_info", f"{camera}/info")
        self.subscribe(Image, f"sim/{camera}/instance_mask", f"{camera}/mask")

    # --- waiting ---------------------------------------------------------------------------
    @staticmethod
    def wait_for(predicate, timeout_s: float, what: str, period_s: float = 0.01):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            time.sleep(period_s)
        raise TimeoutError(f"waited {timeout_s} s for {what}")

    def wait_sim_time(self, duration_s: float, timeout_s: float = 60.0) -> None:
        target = self.clock_s + duration_s
        self.wait_for(lambda: self.clock_s >= target, timeout_s, f"{duration_s} s of sim time")

    def last_joint_state(self):
        with self.lock:
            return self.joint_states[-1] if self.joint_states else None

    def joint_states_since(self, time_s: float):
        with self.lock:
            return [s for s in self.joint_states if s[0] >= time_s]

    def get(self, key):
        with self.lock:
            return self.latest.get(key)

    def controller_status(self) -> dict:
        with self.lock:
            if not self.diagnostics:
                return {}
            for status in self.diagnostics[-1].status:
                if status.name.endswith("arm_controller"):
                    return {v.key: v.value for v in status.values}
        return {}

    def wait_for_graph(self, timeout_s: float = 60.0) -> None:
        self.wait_for(lambda: self.last_joint_state() is not None and self.controller_status(),
                      timeout_s, "joint states and diagnostics from sim_bridge_node")
        self.wait_for(lambda: self.trajectory_pub.get_subscription_count() > 0
                      and self.estop_pub.get_subscription_count() > 0, timeout_s,
                      "the driver's subscriptions")

    def wait_for_trajectory_path(self, timeout_s: float = 30.0) -> None:
        """Discovery is matched on both sides only when the driver has taken a message from
        us: send empty trajectories until one is rejected (``no_points``)."""
        from trajectory_msgs.msg import JointTrajectory

        def rejected():
            self.trajectory_pub.publish(JointTrajectory())
            return int(self.controller_status().get("rejected", "0")) > 0
        self.wait_for(rejected, timeout_s, "the driver to take a trajectory", period_s=0.2)

    def call(self, client, request, timeout_s: float = 30.0):
        if not client.wait_for_service(timeout_sec=timeout_s):
            raise TimeoutError(f"service {client.srv_name} not available")
        future = client.call_async(request)
        self.wait_for(future.done, timeout_s, f"response of {client.srv_name}")
        return future.result()

    def incompatible_qos(self) -> list[str]:
        """Every publisher/subscription pair on the graph whose QoS cannot match (each would
        raise an incompatible-QoS event on both sides)."""
        from rclpy.qos import QoSCompatibility, qos_check_compatible

        problems = []
        for topic, _ in self.node.get_topic_names_and_types():
            for pub in self.node.get_publishers_info_by_topic(topic):
                for sub in self.node.get_subscriptions_info_by_topic(topic):
                    compatible, reason = qos_check_compatible(pub.qos_profile, sub.qos_profile)
                    if compatible == QoSCompatibility.ERROR:
                        problems.append(f"{topic}: {pub.node_name} -> {sub.node_name}: {reason}")
        return problems

    def close(self):
        self._running = False
        self._thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
