"""mock_driver_node: a second driver behind the same contract, kinematic, with no physics.

Like ros2_control's mock hardware components: the arm controller the simulator runs
(cell_core/arm_controller.py: the contract's trajectory semantics, rejections and e-stop) is fed
wall time, and its setpoint is the joint state (perfect tracking). The suction service answers
at once and the vacuum signal mirrors it (``vacuum_follows_suction``), so a task program can run
a pick cycle motion-only. Cameras are absent, or replay the frames of a recording
(``frames_mcap``, e.g. a ``./cell demo --record`` run) restamped with the driver's time.
No ``/clock`` (as on real hardware): every stamp is this node's ROS time (system time).
Interfaces: docs/interfaces.md; conformance: test/driver_contract/.
"""

from __future__ import annotations

import itertools

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory

from cell_core.arm_controller import ArmController, controller_status, joint_limits_for
from cell_core.description import load_cell_description
from cell_core.errors import ParameterError
from cell_core.joint_trajectory import TrajectoryRejected
from cell_core.msg_to_numpy import trajectory_command_from_msg
from cell_core.node_main import run_node
from cell_core.numpy_to_msg import (
    controller_status_msg,
    joint_state_msg,
    key_values,
    seconds_to_time,
)
from cell_core.parameters import read_parameters
from mock_driver_node.config import PARAMETERS, MockDriverConfig
from mock_driver_node.frame_replay import PARTS, FrameReplayError, read_frames

RELIABLE_10 = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
IMAGE_QOS = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
VACUUM_PERIOD_S = 0.05
PART_TYPES = {"color/image_raw": Image, "aligned_depth_to_color/image_raw": Image,
              "color/camera_info": CameraInfo}


class MockDriverNode(Node):
    def __init__(self):
        super().__init__("mock_driver_node")
        self.config = MockDriverConfig(**read_parameters(self, PARAMETERS))
        self.cell = load_cell_description(self.config.cell_description or None)
        self.arm = self.cell.arm
        self.controller = ArmController(joint_limits_for(self.cell),
                                        list(self.arm.home_positions_rad),
                                        self.config.start_tolerance_rad)
        self.positions, self.velocities = self.controller.setpoint(self.now_s())
        self.suction_on = False
        self._joint_pub = self.create_publisher(JointState, "joint_states", RELIABLE_10)
        self._vacuum_pub = self.create_publisher(Bool, "gripper/vacuum", RELIABLE_10)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics",
                                                      RELIABLE_10)
        self.create_subscription(JointTrajectory, "arm_controller/joint_trajectory",
                                 self._on_trajectory, RELIABLE_10)
        self.create_subscription(Bool, "estop", self._on_estop, RELIABLE_10)
        self.create_service(SetBool, "gripper/set_suction", self._on_set_suction)
        self._frames, self._camera_pubs = {}, {}
        if self.config.frames_mcap:
            try:
                frames = read_frames(self.config.frames_mcap, list(self.cell.cameras))
            except FrameReplayError as error:
                raise ParameterError(self.get_name(), "frames_mcap", self.config.frames_mcap,
                                     f"a recording with every camera's frames ({error})"
                                     ) from error
            for name, camera in self.cell.cameras.items():
                self._frames[name] = itertools.cycle(frames[name])
                self._camera_pubs[name] = {
                    part: self.create_publisher(PART_TYPES[part], f"{name}/{part}", IMAGE_QOS)
                    for part in PARTS}
                rate_hz = self.config.camera_rate_hz or camera.rate_hz
                self.create_timer(1.0 / rate_hz, lambda n=name: self._publish_frame(n))
        self._last_vacuum = None
        self._next_vacuum_s = 0.0
        self.create_timer(1.0 / self.config.joint_state_rate_hz, self._tick)
        self.create_timer(1.0 / self.config.diagnostics_rate_hz, self._publish_diagnostics)
        self.get_logger().info(
            f"mock driver for '{self.arm.name}': kinematic, cameras "
            f"{'replayed from ' + self.config.frames_mcap if self._frames else 'absent'}")

    def now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    @property
    def vacuum(self) -> bool:
        return self.suction_on and self.config.vacuum_follows_suction

    def _tick(self) -> None:
        now = self.now_s()
        self.positions, self.velocities = self.controller.setpoint(now)
        self._joint_pub.publish(joint_state_msg(now, self.arm.joint_names, self.positions,
                                                self.velocities))
        if self.vacuum != self._last_vacuum or now >= self._next_vacuum_s:
            self._last_vacuum = self.vacuum
            self._vacuum_pub.publish(Bool(data=self.vacuum))
            self._next_vacuum_s = now + VACUUM_PERIOD_S

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        try:
            spline = self.controller.submit(trajectory_command_from_msg(msg), self.positions,
                                            self.now_s())
        except TrajectoryRejected as rejection:
            self.get_logger().error(str(rejection))
            self._publish_diagnostics()
            return
        self.get_logger().info(f"executing {len(msg.points)} points over "
                               f"{spline.duration_s:.3f} s")

    def _on_estop(self, msg: Bool) -> None:
        pressed = bool(msg.data)
        if pressed != self.controller.estop_active:
            self.controller.set_estop(pressed, self.now_s())
            self.get_logger().warning(f"e-stop {'pressed' if pressed else 'released'}")
            self._publish_diagnostics()

    def _on_set_suction(self, request: SetBool.Request, response: SetBool.Response):
        self.suction_on = bool(request.data)
        response.success = True
        response.message = f"suction {'on' if self.suction_on else 'off'}"
        return response

    def _publish_frame(self, camera: str) -> None:
        frame = next(self._frames[camera])
        stamp = seconds_to_time(self.now_s())
        for part, publisher in self._camera_pubs[camera].items():
            message = deserialize_message(frame.cdr[part], PART_TYPES[part])
            message.header.stamp = stamp
            publisher.publish(message)

    def _publish_diagnostics(self) -> None:
        now = self.now_s()
        arm = controller_status_msg("mock_driver_node: arm_controller", self.arm.name,
                                    controller_status(self.controller, now))
        gripper = DiagnosticStatus(level=DiagnosticStatus.OK, name="mock_driver_node: gripper",
                                   hardware_id="suction",
                                   message="holding" if self.vacuum else "empty")
        gripper.values = key_values({"suction_on": self.suction_on, "vacuum": self.vacuum})
        array = DiagnosticArray()
        array.header.stamp = seconds_to_time(now)
        array.status = [arm, gripper]
        self._diagnostics_pub.publish(array)


def main(args=None) -> int:
    return run_node(MockDriverNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
