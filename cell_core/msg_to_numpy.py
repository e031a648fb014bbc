"""ROS messages to plain Python/numpy values. Imports message packages only, never rclpy."""

from __future__ import annotations

import numpy as np

from cell_core.errors import MessageConversionError
from cell_core.poses import matrix_from_xyz_quat
from cell_core.trajectory_command import TrajectoryCommand, TrajectoryPointCommand


def time_to_seconds(stamp) -> float:
    """builtin_interfaces/Time or Duration to seconds."""
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def stamp_key(stamp) -> str:
    """A stamp as the exact text the cell's request ids use: ``"<sec>.<nanosec, 9 digits>"``."""
    return f"{stamp.sec}.{stamp.nanosec:09d}"


def trajectory_command_from_msg(msg) -> TrajectoryCommand:
    """trajectory_msgs/JointTrajectory to an unchecked command (sizes kept as received)."""
    return TrajectoryCommand(
        stamp_s=time_to_seconds(msg.header.stamp),
        joint_names=tuple(msg.joint_names),
        points=tuple(
            TrajectoryPointCommand(
                time_from_start_s=time_to_seconds(point.time_from_start),
                positions=np.asarray(point.positions, dtype=float),
                velocities=np.asarray(point.velocities, dtype=float),
                accelerations=np.asarray(point.accelerations, dtype=float),
            )
            for point in msg.points
        ),
    )


def pose_msg_to_matrix(pose) -> np.ndarray:
    """geometry_msgs/Pose to a (4, 4) matrix."""
    q = pose.orientation
    quat = np.array([q.x, q.y, q.z, q.w])
    norm = np.linalg.norm(quat)
    if not np.isfinite(quat).all() or norm < 1e-9:
        raise MessageConversionError(f"pose orientation {quat.tolist()} is not a rotation")
    p = pose.position
    return matrix_from_xyz_quat([p.x, p.y, p.z], quat / norm)


def joint_state_positions(msg, joint_names) -> np.ndarray:
    """sensor_msgs/JointState positions in ``joint_names`` order [rad]."""
    index = {name: i for i, name in enumerate(msg.name)}
    missing = [n for n in joint_names if n not in index]
    if missing or len(msg.position) != len(msg.name):
        raise MessageConversionError(
            f"joint state lacks {missing} or has {len(msg.position)} positions for "
            f"{len(msg.name)} names")
    return np.array([msg.position[index[n]] for n in joint_names], dtype=float)


_DEPTH_ENCODINGS = {"16UC1": (np.uint16, 1e-3), "mono16": (np.uint16, 1e-3),
                    "32FC1": (np.float32, 1.0)}


def image_to_array(msg) -> np.ndarray:
    """sensor_msgs/Image (rgb8, bgr8, mono8, 16UC1, mono16, 32FC1) to an array, row-major."""
    if msg.encoding in ("rgb8", "bgr8"):
        dtype, channels = np.uint8, 3
    elif msg.encoding == "mono8":
        dtype, channels = np.uint8, 1
    elif msg.encoding in _DEPTH_ENCODINGS:
        dtype, channels = _DEPTH_ENCODINGS[msg.encoding][0], 1
    else:
        raise MessageConversionError(f"unsupported image encoding '{msg.encoding}'")
    item = np.dtype(dtype).itemsize * channels
    if msg.width == 0 or msg.height == 0 or msg.step < msg.width * item:
        raise MessageConversionError(
            f"image {msg.width}x{msg.height} with step {msg.step} cannot hold {msg.encoding}")
    if len(msg.data) != msg.step * msg.height:
        raise MessageConversionError(
            f"image data has {len(msg.data)} bytes; {msg.height} rows of {msg.step} expected")
    raw = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(msg.height, msg.step)
    pixels = raw[:, : msg.width * item].copy().view(np.dtype(dtype).newbyteorder(
        ">" if msg.is_bigendian else "<"))
    image = pixels.reshape(msg.height, msg.width, channels)
    if msg.encoding == "bgr8":
        image = image[:, :, ::-1]
    return image[:, :, 0] if channels == 1 else image


def depth_image_to_metres(msg) -> np.ndarray:
    """Depth image to float [m]; 0 and non-finite read as NaN (invalid)."""
    if msg.encoding not in _DEPTH_ENCODINGS:
        raise MessageConversionError(f"depth encoding '{msg.encoding}' is not 16UC1 or 32FC1")
    depth = image_to_array(msg).astype(np.float64) * _DEPTH_ENCODINGS[msg.encoding][1]
    return np.where(np.isfinite(depth) & (depth > 0), depth, np.nan)


def camera_matrix_from_info(msg) -> np.ndarray:
    """sensor_msgs/CameraInfo K as a (3, 3) matrix; rejects an unset or non-finite K."""
    k = np.asarray(msg.k, dtype=float).reshape(3, 3)
    if not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0 or k[2, 2] != 1.0:
        raise MessageConversionError(f"camera_info K {k.ravel().tolist()} is not a pinhole K")
    return k
