"""Plain Python/numpy values to ROS messages. Imports message packages only, never rclpy."""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Pose, Quaternion
from sensor_msgs.msg import CameraInfo, Image, JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from cell_core.poses import xyz_quat_from_matrix


def seconds_to_time(seconds: float) -> Time:
    sec = math.floor(seconds)
    return Time(sec=int(sec), nanosec=min(int(round((seconds - sec) * 1e9)), 999_999_999))


def seconds_to_duration(seconds: float) -> Duration:
    sec = math.floor(seconds)
    return Duration(sec=int(sec), nanosec=min(int(round((seconds - sec) * 1e9)), 999_999_999))


def matrix_to_pose_msg(pose: np.ndarray) -> Pose:
    xyz, quat = xyz_quat_from_matrix(pose)
    return Pose(position=Point(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
                orientation=Quaternion(x=float(quat[0]), y=float(quat[1]), z=float(quat[2]),
                                       w=float(quat[3])))


def xyz_quat_to_pose_msg(xyz, quat_xyzw) -> Pose:
    return Pose(position=Point(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
                orientation=Quaternion(x=float(quat_xyzw[0]), y=float(quat_xyzw[1]),
                                       z=float(quat_xyzw[2]), w=float(quat_xyzw[3])))


def joint_state_msg(stamp_s: float, names, positions, velocities) -> JointState:
    msg = JointState()
    msg.header.stamp = seconds_to_time(stamp_s)
    msg.name = list(names)
    msg.position = [float(v) for v in positions]
    msg.velocity = [float(v) for v in velocities]
    return msg


def joint_trajectory_msg(joint_names, times_s, positions, velocities,
                         accelerations=None, stamp_s: float = 0.0) -> JointTrajectory:
    """(N,) times [s] and (N, J) arrays to a JointTrajectory (stamp 0: start now)."""
    msg = JointTrajectory()
    msg.header.stamp = seconds_to_time(stamp_s)
    msg.joint_names = list(joint_names)
    for k, time_s in enumerate(times_s):
        point = JointTrajectoryPoint()
        point.time_from_start = seconds_to_duration(float(time_s))
        point.positions = [float(v) for v in positions[k]]
        point.velocities = [float(v) for v in velocities[k]]
        if accelerations is not None:
            point.accelerations = [float(v) for v in accelerations[k]]
        msg.points.append(point)
    return msg


def image_msg(stamp_s: float, frame_id: str, array: np.ndarray, encoding: str) -> Image:
    """(H, W, 3) uint8 as rgb8, or (H, W) uint16 as 16UC1/mono16 (little endian)."""
    msg = Image()
    msg.header.stamp = seconds_to_time(stamp_s)
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(array.shape[0]), int(array.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    contiguous = np.ascontiguousarray(array)
    msg.step = int(contiguous.strides[0])
    msg.data = contiguous.tobytes()
    return msg


def camera_info_msg(stamp_s: float, frame_id: str, width: int, height: int,
                    camera_matrix: np.ndarray) -> CameraInfo:
    """Rectified pinhole camera_info: K, identity R, P = [K | 0], no distortion."""
    msg = CameraInfo()
    msg.header.stamp = seconds_to_time(stamp_s)
    msg.header.frame_id = frame_id
    msg.width, msg.height = int(width), int(height)
    msg.distortion_model = "plumb_bob"
    msg.d = [0.0] * 5
    msg.k = [float(v) for v in camera_matrix.ravel()]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    projection = np.zeros((3, 4))
    projection[:, :3] = camera_matrix
    msg.p = [float(v) for v in projection.ravel()]
    return msg


def controller_status_msg(name: str, hardware_id: str, status) -> DiagnosticStatus:
    """cell_core.arm_controller.controller_status()'s (level, message, values) as a message."""
    level, message, values = status
    msg = DiagnosticStatus(level={"ok": DiagnosticStatus.OK, "warn": DiagnosticStatus.WARN,
                                  "error": DiagnosticStatus.ERROR}[level],
                           name=name, hardware_id=hardware_id, message=message)
    msg.values = key_values(values)
    return msg


def key_values(values: dict) -> list[KeyValue]:
    return [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
