"""./cell demo --foxglove: a live Foxglove view of the cell over a WebSocket on localhost.

A node of its own (it only listens to the cell's topics) that serves, with foxglove-sdk, on
``ws://127.0.0.1:<port>`` (open it in Foxglove: "Open connection", Foxglove WebSocket):

- ``/<camera>/color``: each camera's colour image, thinned to ``image_rate_hz``;
- ``/<camera>/overlay``: perception's annotated image of that camera (faces, pick points);
- ``/scene``: a 3D scene in ``world``: bins and objects as perception sees them, pick poses
  (arrows down the approach), the robot (a line through its joint origins from the latest joint
  state), the planned tool path (FK of the planner's latest trajectory) and the executed one;
- ``/metrics``: the task node's live status (phase, transferred, picks per hour, ...) as JSON,
  for Foxglove's plot and table panels.

The scene is redrawn whole at ``scene_rate_hz`` (every entity is replaced), so objects that
perception no longer sees disappear.
"""

from __future__ import annotations

import json
import time

import foxglove
import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from foxglove.channels import RawImageChannel, SceneUpdateChannel
from foxglove.messages import RawImage, SceneEntityDeletion, SceneEntityDeletionType, SceneUpdate
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import Image, JointState
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from cell_core.description import load_cell_description
from cell_core.errors import MessageConversionError
from cell_core.kinematics import ArmKinematics
from cell_core.msg_to_numpy import joint_state_positions, time_to_seconds
from cell_launcher.foxglove_scene import line_entity, marker_entity, timestamp

SENSOR_QOS = QoSProfile(depth=2, reliability=ReliabilityPolicy.BEST_EFFORT)
EXECUTED_POINTS = 600     # the executed tool path keeps this many points
EXECUTED_PERIOD_S = 0.05  # one point of it per this much sim time
PLANNED_POINTS = 120      # the planned tool path is drawn through at most this many points
PICK_ARROW_M = 0.10
METRICS_SCHEMA = {"title": "pick_place_cell task status", "type": "object",
                  "additionalProperties": True,
                  "properties": {"phase": {"type": "string"}, "transferred": {"type": "number"},
                                 "attempts": {"type": "number"}, "level": {"type": "integer"}}}


def pick_arrow_orientation(quaternion_xyzw) -> np.ndarray:
    """Foxglove arrows point along +x: turn +x onto the pick pose's -z (the approach)."""
    return (Rotation.from_quat(quaternion_xyzw) * Rotation.from_euler("y", 90, degrees=True)
            ).as_quat()


def _number_or_text(text: str):
    try:
        return float(text)
    except ValueError:
        return text


class LiveViewNode(Node):
    def __init__(self):
        super().__init__("cell_live_view")
        port = int(self.declare_parameter("port", 8765).value)
        self.image_period_s = 1.0 / max(1e-3, float(
            self.declare_parameter("image_rate_hz", 2.0).value))
        scene_rate_hz = float(self.declare_parameter("scene_rate_hz", 10.0).value)
        cell = load_cell_description(self.declare_parameter("cell_description", "").value or None)
        self.arm = cell.arm
        self.kinematics = ArmKinematics(self.arm)
        self.scene_channel = SceneUpdateChannel("/scene")
        self.metrics_channel = foxglove.Channel(
            "/metrics", message_encoding="json", schema=foxglove.Schema(
                name="pick_place_cell.TaskStatus", encoding="jsonschema",
                data=json.dumps(METRICS_SCHEMA).encode()))
        self.camera_by_frame = {camera.optical_frame: name
                                for name, camera in cell.cameras.items()}
        self.color_channels, self.overlay_channels, self._last_image_s = {}, {}, {}
        for name in cell.cameras:
            self.color_channels[name] = RawImageChannel(f"/{name}/color")
            self.overlay_channels[name] = RawImageChannel(f"/{name}/overlay")
            self.create_subscription(Image, f"{name}/color/image_raw",
                                     lambda m, n=name: self._on_color(n, m), SENSOR_QOS)
        self.create_subscription(Image, "perception/annotated", self._on_annotated, SENSOR_QOS)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.markers: dict[str, MarkerArray] = {}
        for topic in ("perception/bins", "perception/objects"):
            self.create_subscription(MarkerArray, topic,
                                     lambda m, t=topic: self.markers.__setitem__(t, m), reliable)
        self.picks: PoseArray | None = None
        self.create_subscription(PoseArray, "perception/picks",
                                 lambda m: setattr(self, "picks", m), reliable)
        self.joint_positions: np.ndarray | None = None
        self.time_s = 0.0
        self.executed: list[np.ndarray] = []
        self._last_executed_s = -1e9
        self.create_subscription(JointState, "joint_states", self._on_joint_state, SENSOR_QOS)
        self.planned: np.ndarray | None = None
        self.create_subscription(JointTrajectory, "planner/trajectory", self._on_plan, reliable)
        self.create_subscription(DiagnosticStatus, "task/status", self._on_task_status, reliable)
        self.create_timer(1.0 / scene_rate_hz, self._publish_scene)
        # Started once every channel exists: a client that connected while they were being
        # made was refused the last ones ("attempted to subscribe to unknown channel": no
        # target camera images in a whole run).
        self.server = foxglove.start_server(name="pick_place_cell", host="127.0.0.1", port=port)
        self.get_logger().info(f"Foxglove WebSocket on ws://127.0.0.1:{port}")

    # --- images -----------------------------------------------------------------------------
    def _raw_image(self, msg: Image) -> RawImage:
        return RawImage(timestamp=timestamp(time_to_seconds(msg.header.stamp)),
                        frame_id=msg.header.frame_id, width=msg.width, height=msg.height,
                        encoding=msg.encoding, step=msg.step, data=bytes(msg.data))

    def _on_color(self, camera: str, msg: Image) -> None:
        now_s = time.monotonic()
        if now_s - self._last_image_s.get(camera, -1e9) < self.image_period_s:
            return
        self._last_image_s[camera] = now_s
        self.color_channels[camera].log(self._raw_image(msg), log_time=time.time_ns())

    def _on_annotated(self, msg: Image) -> None:
        camera = self.camera_by_frame.get(msg.header.frame_id)
        if camera is not None:
            self.overlay_channels[camera].log(self._raw_image(msg), log_time=time.time_ns())

    # --- arm ----------------------------------------------------------------------------------
    def _on_joint_state(self, msg: JointState) -> None:
        try:
            self.joint_positions = joint_state_positions(msg, self.arm.joint_names)
        except MessageConversionError:
            return
        self.time_s = time_to_seconds(msg.header.stamp)
        if self.time_s - self._last_executed_s >= EXECUTED_PERIOD_S:
            self._last_executed_s = self.time_s
            self.executed.append(self.kinematics.tool_pose_world(self.joint_positions)[:3, 3])
            del self.executed[:-EXECUTED_POINTS]

    def _on_plan(self, msg: JointTrajectory) -> None:
        if not msg.points or list(msg.joint_names) != list(self.arm.joint_names):
            return
        step = max(1, len(msg.points) // PLANNED_POINTS)
        points = [*msg.points[::step], msg.points[-1]]
        self.planned = np.array([self.kinematics.tool_pose_world(p.positions)[:3, 3]
                                 for p in points])

    def _on_task_status(self, msg: DiagnosticStatus) -> None:
        values = {v.key: _number_or_text(v.value) for v in msg.values}
        level = msg.level if isinstance(msg.level, int) else int.from_bytes(msg.level, "little")
        self.metrics_channel.log({"level": level, "message": msg.message, **values},
                                 log_time=time.time_ns())

    # --- scene --------------------------------------------------------------------------------
    def _publish_scene(self) -> None:
        entities = []
        for topic, array in self.markers.items():
            for marker in array.markers:
                p, q, s, c = (marker.pose.position, marker.pose.orientation, marker.scale,
                              marker.color)
                entity = marker_entity(f"{topic}/{marker.ns}/{marker.id}", marker.type,
                                       (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), (s.x, s.y, s.z),
                                       (c.r, c.g, c.b, c.a or 1.0), self.time_s,
                                       marker.header.frame_id or "world")
                if entity is not None:
                    entities.append(entity)
        if self.picks is not None:
            for index, pick in enumerate(self.picks.poses):
                q = (pick.orientation.x, pick.orientation.y, pick.orientation.z,
                     pick.orientation.w)
                if not np.isfinite(q).all() or np.linalg.norm(q) < 1e-9:
                    continue
                approach = Rotation.from_quat(q).apply([0.0, 0.0, 1.0])
                tail = np.array([pick.position.x, pick.position.y, pick.position.z]) + \
                    PICK_ARROW_M * approach
                entities.append(marker_entity(
                    f"pick/{index}", 0, tail, pick_arrow_orientation(q),
                    (PICK_ARROW_M, 0.008, 0.02), (0.1, 0.9, 0.1, 1.0) if index == 0 else
                    (0.6, 0.6, 0.6, 0.8), self.time_s))
        if self.joint_positions is not None:
            entities.append(line_entity("robot", self.kinematics.chain_points_world(
                self.joint_positions), (1.0, 0.55, 0.0, 1.0), 12.0, self.time_s))
        if self.planned is not None:
            entities.append(line_entity("planned_tool_path", self.planned, (0.2, 0.4, 1.0, 1.0),
                                        3.0, self.time_s))
        if len(self.executed) >= 2:
            entities.append(line_entity("executed_tool_path", np.array(self.executed),
                                        (1.0, 0.2, 0.2, 1.0), 2.0, self.time_s))
        update = SceneUpdate(deletions=[SceneEntityDeletion(
            timestamp=timestamp(self.time_s), type=SceneEntityDeletionType.All, id="")],
            entities=entities)
        self.scene_channel.log(update, log_time=time.time_ns())

    def close(self) -> None:
        self.server.stop()


def main(args=None) -> int:
    from cell_core.node_main import run_node

    return run_node(LiveViewNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
