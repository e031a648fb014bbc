"""Rigid transforms as 4x4 homogeneous matrices (SI units, quaternions x, y, z, w).

A matrix ``T_a_b`` maps coordinates in frame b to frame a: ``p_a = T_a_b @ p_b``. Names in the
code say which frames a pose relates, e.g. ``tool_pose_world`` is ``T_world_tool``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


def matrix_from_xyz_quat(xyz, quat_xyzw) -> np.ndarray:
    """(3,) translation [m] and (4,) quaternion (x, y, z, w) to a (4, 4) matrix."""
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_quat(np.asarray(quat_xyzw, dtype=float)).as_matrix()
    pose[:3, 3] = np.asarray(xyz, dtype=float)
    return pose


def matrix_from_xyz_rpy(xyz, rpy_rad) -> np.ndarray:
    """URDF-style origin: R = Rz(yaw) Ry(pitch) Rx(roll), fixed axes."""
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("xyz", np.asarray(rpy_rad, dtype=float)).as_matrix()
    pose[:3, 3] = np.asarray(xyz, dtype=float)
    return pose


def xyz_quat_from_matrix(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(4, 4) matrix to ((3,) translation [m], (4,) quaternion x, y, z, w)."""
    return pose[:3, 3].copy(), quat_from_rotation(pose[:3, :3])


# One rotation at a time, in the planner's inner loops (an IK iteration, a collision check with
# an object held): scipy 1.17's Rotation takes 0.26-0.32 ms to convert a single matrix (its
# array-API dispatch), which was 20 % of the planner's time. These are the same conversions for
# one (3, 3) matrix in a few microseconds; the tests check them against scipy.
def quat_from_rotation(rotation: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix to a unit quaternion (x, y, z, w) with w >= 0 (Shepperd's method:
    from the largest of the diagonal and the trace, so it stays accurate near 180 deg)."""
    m = np.asarray(rotation, dtype=float)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    k = int(np.argmax((m[0, 0], m[1, 1], m[2, 2], trace)))
    if k == 3:
        q = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1], 1.0 + trace])
    else:
        i, j, n = k, (k + 1) % 3, (k + 2) % 3
        q = np.empty(4)
        q[i] = 1.0 + 2.0 * m[i, i] - trace
        q[j] = m[j, i] + m[i, j]
        q[n] = m[n, i] + m[i, n]
        q[3] = m[n, j] - m[j, n]
    q /= np.linalg.norm(q)
    return -q if q[3] < 0.0 else q


def rotvec_from_rotation(rotation: np.ndarray) -> np.ndarray:
    """(3, 3) rotation matrix to its rotation vector (axis times angle in [0, pi]) [rad]."""
    q = quat_from_rotation(rotation)
    sin_half = float(np.linalg.norm(q[:3]))
    angle = 2.0 * np.arctan2(sin_half, q[3])
    # angle / sin(angle / 2), by its series where both are tiny (as scipy does)
    scale = angle / np.sin(angle / 2.0) if angle > 1e-3 else 2.0 + angle**2 / 12.0
    return q[:3] * scale


def tilt_from_down_deg(pose: np.ndarray) -> float:
    """How far the pose's z axis (a tool's, or into a face) is from straight down [deg]."""
    return float(np.degrees(np.arccos(np.clip(-pose[2, 2], -1.0, 1.0))))


def invert(pose: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform."""
    inverse = np.eye(4)
    inverse[:3, :3] = pose[:3, :3].T
    inverse[:3, 3] = -pose[:3, :3].T @ pose[:3, 3]
    return inverse


def transform_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (N, 3) points."""
    return points @ pose[:3, :3].T + pose[:3, 3]


def yaw_matrix(center_xyz, yaw_rad: float) -> np.ndarray:
    """Pose with the given origin and a rotation about world z only."""
    return matrix_from_xyz_rpy(center_xyz, (0.0, 0.0, yaw_rad))


@dataclass(frozen=True)
class FixedTransform:
    """A fixed transform ``T_parent_child``, as the cell description writes it."""

    parent_frame: str
    child_frame: str
    translation_m: tuple[float, float, float]
    rotation_rpy_rad: tuple[float, float, float]

    @property
    def matrix(self) -> np.ndarray:
        return matrix_from_xyz_rpy(self.translation_m, self.rotation_rpy_rad)
