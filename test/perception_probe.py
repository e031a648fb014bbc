"""A test-side client of perception_node over DDS: detection requests and their answers,
and publishers for tests that play the camera themselves."""

from __future__ import annotations

import threading

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseArray
from graph_probe import GraphProbe
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from cell_core.msg_to_numpy import stamp_key
from cell_core.numpy_to_msg import seconds_to_time

QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class PerceptionProbe:
    def __init__(self, probe: GraphProbe, camera: str = "source_camera"):
        self.probe = probe
        node = probe.node
        self._lock = threading.Lock()
        self.statuses: dict[str, dict] = {}
        self.picks: list[PoseArray] = []
        self.bins: list[MarkerArray] = []
        self.objects: list[MarkerArray] = []
        self.request_pub = node.create_publisher(Header, "perception/detect", QOS)
        node.create_subscription(DiagnosticStatus, "perception/status", self._on_status, QOS)
        node.create_subscription(PoseArray, "perception/picks", self._keep(self.picks), QOS)
        node.create_subscription(MarkerArray, "perception/bins", self._keep(self.bins), QOS)
        node.create_subscription(MarkerArray, "perception/objects", self._keep(self.objects),
                                 QOS)
        # For tests that play the camera themselves.
        self.color_pub = node.create_publisher(Image, f"{camera}/color/image_raw", QOS)
        self.depth_pub = node.create_publisher(
            Image, f"{camera}/aligned_depth_to_color/image_raw", QOS)
        self.info_pub = node.create_publisher(CameraInfo, f"{camera}/color/camera_info", QOS)

    def _keep(self, store):
        def keep(msg):
            with self._lock:
                store.append(msg)
        return keep

    def _on_status(self, msg):
        with self._lock:
            self.statuses[msg.hardware_id] = {v.key: v.value for v in msg.values}

    def wait_ready(self, timeout_s: float = 60.0) -> None:
        self.probe.wait_for(lambda: self.request_pub.get_subscription_count() > 0, timeout_s,
                            "perception_node's request subscription")

    def request(self, stamp_s: float, frame_id: str = "source") -> str:
        header = Header()
        header.stamp, header.frame_id = seconds_to_time(stamp_s), frame_id
        self.request_pub.publish(header)
        return stamp_key(header.stamp)

    def status(self, key: str, timeout_s: float = 30.0) -> dict:
        self.probe.wait_for(lambda: key in self.statuses, timeout_s, f"status of {key}")
        with self._lock:
            return self.statuses[key]
