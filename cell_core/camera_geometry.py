"""Pinhole camera geometry shared by the simulator (to render and test) and perception."""

from __future__ import annotations

import numpy as np


def back_project(depth_m: np.ndarray, camera_matrix: np.ndarray) -> np.ndarray:
    """(H, W) depth [m] to (H, W, 3) points in the optical frame; invalid depth gives NaN."""
    h, w = depth_m.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    z = np.where(depth_m > 0, depth_m, np.nan)
    x = (u - camera_matrix[0, 2]) * z / camera_matrix[0, 0]
    y = (v - camera_matrix[1, 2]) * z / camera_matrix[1, 1]
    return np.stack([x, y, z], axis=-1)


def project(points_optical: np.ndarray, camera_matrix: np.ndarray) -> np.ndarray:
    """(N, 3) points in the optical frame to (N, 2) pixel coordinates (u, v)."""
    z = points_optical[:, 2]
    u = camera_matrix[0, 0] * points_optical[:, 0] / z + camera_matrix[0, 2]
    v = camera_matrix[1, 1] * points_optical[:, 1] / z + camera_matrix[1, 2]
    return np.stack([u, v], axis=-1)
