"""Organized point clouds in the world frame from aligned depth, and their normals.

Kept organized (H, W, 3) so image-space neighbourhoods (edges, region growing, distance
transforms) and 3D geometry share one index. Invalid depth is NaN and stays NaN.
"""

from __future__ import annotations

import cv2
import numpy as np

from cell_core.camera_geometry import back_project
from cell_core.poses import transform_points


def filtered_depth_m(depth_m: np.ndarray, kernel_px: int = 5) -> np.ndarray:
    """Depth [m] median filtered (drops speckle and isolated dropouts); NaN and 0 are invalid
    in, 0 is invalid out."""
    clean = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0.0).astype(np.float32)
    return cv2.medianBlur(clean, kernel_px).astype(np.float64)


def world_points(depth_m: np.ndarray, camera_matrix: np.ndarray,
                 camera_pose_world: np.ndarray) -> np.ndarray:
    """(H, W) depth [m] to (H, W, 3) world points (T_world_optical applied); NaN if invalid."""
    optical = back_project(depth_m, camera_matrix)
    shape = optical.shape
    return transform_points(camera_pose_world, optical.reshape(-1, 3)).reshape(shape)


def normals(points: np.ndarray, step_px: int = 2) -> np.ndarray:
    """(H, W, 3) unit normals from central differences ``step_px`` apart, oriented toward +z
    (up, toward the cameras above the table); NaN where a neighbour is invalid."""
    s = step_px
    du = np.full_like(points, np.nan)
    dv = np.full_like(points, np.nan)
    du[:, s:-s] = points[:, 2 * s:] - points[:, :-2 * s]
    dv[s:-s, :] = points[2 * s:, :] - points[:-2 * s, :]
    n = np.cross(du, dv)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / length
    flip = n[..., 2] < 0
    n[flip] *= -1.0
    return n
