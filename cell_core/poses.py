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
    return pose[:3, 3].copy(), Rotation.from_matrix(pose[:3, :3]).as_quat()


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
