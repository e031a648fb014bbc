"""Pinhole RGB-D camera geometry for rendering with pybullet (OpenGL conventions).

The description gives the color optical frame (REP-103: z forward, x right, y down) and pinhole
intrinsics. OpenGL cameras look along -z with y up, so the view matrix is the inverse of
``T_world_optical @ diag(1, -1, -1, 1)``; the projection matrix is built from fx, fy, cx, cy so the
rendered image matches the published camera_info exactly (pybullet's FOV helper cannot express an
off-centre principal point).
"""

from __future__ import annotations

import numpy as np

from cell_core.description import CameraDescription
from cell_core.poses import invert

OPTICAL_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])


def view_matrix(camera: CameraDescription) -> list[float]:
    """Column-major 4x4 OpenGL view matrix (world -> eye), as pybullet expects."""
    world_from_gl = camera.extrinsics.matrix @ OPTICAL_TO_OPENGL
    return invert(world_from_gl).T.ravel().tolist()


def projection_matrix(camera: CameraDescription, near_m: float, far_m: float) -> list[float]:
    """Column-major OpenGL projection matrix reproducing the pinhole intrinsics."""
    w, h = camera.width_px, camera.height_px
    projection = np.zeros((4, 4))
    projection[0, 0] = 2.0 * camera.fx_px / w
    projection[1, 1] = 2.0 * camera.fy_px / h
    # Image u grows right and v grows down; NDC x grows right and y grows up.
    # camera_info puts integer (u, v) at pixel centres: pixel u spans NDC -1 + [2u, 2u+2]/w.
    projection[0, 2] = 1.0 - (2.0 * camera.cx_px + 1.0) / w
    projection[1, 2] = (2.0 * camera.cy_px + 1.0) / h - 1.0
    projection[2, 2] = -(far_m + near_m) / (far_m - near_m)
    projection[2, 3] = -2.0 * far_m * near_m / (far_m - near_m)
    projection[3, 2] = -1.0
    return projection.T.ravel().tolist()


def depth_buffer_to_metres(buffer: np.ndarray, near_m: float, far_m: float) -> np.ndarray:
    """OpenGL depth buffer in [0, 1] to z along the optical axis [m]."""
    return far_m * near_m / (far_m - (far_m - near_m) * buffer)
