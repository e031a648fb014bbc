"""Bin poses as perception publishes them (visualization_msgs/Marker CUBEs of the inner
volume, ns ``bins``, text starting with the bin name), back to ``BinPose``s. No rclpy: any
object with the Marker fields works."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from cell_core.description import BinPose, CellDescription

CENTRE_STEP_M = 0.001  # measured poses are rounded, so a repeated scene hits the cache
YAW_STEP_RAD = math.radians(0.1)


def bin_poses_from_markers(markers, cell: CellDescription) -> dict[str, BinPose]:
    poses = {}
    for marker in markers:
        if marker.ns != "bins" or not marker.text:
            continue
        name = marker.text.split()[0]
        if name not in cell.bins:
            continue
        o = marker.pose.orientation
        quaternion = np.array([o.x, o.y, o.z, o.w], dtype=float)
        if not np.all(np.isfinite(quaternion)) or np.linalg.norm(quaternion) < 1e-9:
            continue
        yaw = float(Rotation.from_quat(quaternion).as_euler("xyz")[2])
        centre = (marker.pose.position.x, marker.pose.position.y)
        size = (marker.scale.x, marker.scale.y, marker.scale.z)
        if not all(math.isfinite(v) for v in (*centre, *size)) or min(size) <= 0:
            continue
        poses[name] = BinPose(
            (round(centre[0] / CENTRE_STEP_M) * CENTRE_STEP_M,
             round(centre[1] / CENTRE_STEP_M) * CENTRE_STEP_M),
            round(yaw / YAW_STEP_RAD) * YAW_STEP_RAD,
            tuple(round(v / CENTRE_STEP_M) * CENTRE_STEP_M for v in size))
    return poses
