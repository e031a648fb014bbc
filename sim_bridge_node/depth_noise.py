"""D435-class depth noise: error growing with distance squared, dropouts at depth edges.

Stereo depth error is sigma_z = z^2 * subpixel / (focal * baseline) (Intel's D400 depth-error
model). Pixels next to a depth step (occlusion boundaries, where stereo matching fails) read 0
with ``edge_dropout_probability``, and any pixel reads 0 with ``random_dropout_probability``.
Depth is quantized to millimetres like the driver's 16UC1 output.
"""

from __future__ import annotations

import numpy as np

from cell_core.description import DepthNoise


def depth_sigma_m(depth_m: np.ndarray, noise: DepthNoise) -> np.ndarray:
    return depth_m**2 * noise.subpixel_px / (noise.stereo_focal_px * noise.baseline_m)


def depth_edges(depth_m: np.ndarray, threshold_m: float) -> np.ndarray:
    """Pixels with a neighbour (4-connected) more than ``threshold_m`` nearer or farther."""
    edges = np.zeros(depth_m.shape, dtype=bool)
    vertical = np.abs(np.diff(depth_m, axis=0)) > threshold_m
    horizontal = np.abs(np.diff(depth_m, axis=1)) > threshold_m
    edges[:-1] |= vertical
    edges[1:] |= vertical
    edges[:, :-1] |= horizontal
    edges[:, 1:] |= horizontal
    return edges


def apply_depth_noise(depth_m: np.ndarray, noise: DepthNoise,
                      rng: np.random.Generator) -> np.ndarray:
    """Noisy copy of an ideal depth image [m]; 0 marks invalid pixels."""
    valid = depth_m > 0
    noisy = depth_m + rng.standard_normal(depth_m.shape) * depth_sigma_m(depth_m, noise)
    dropout = rng.random(depth_m.shape) < noise.random_dropout_probability
    edges = depth_edges(depth_m, noise.edge_threshold_m)
    dropout |= edges & (rng.random(depth_m.shape) < noise.edge_dropout_probability)
    return np.where(valid & ~dropout, noisy, 0.0)


def to_millimetres_u16(depth_m: np.ndarray, min_m: float, max_m: float) -> np.ndarray:
    """Depth [m] to uint16 millimetres; out of range or invalid reads 0."""
    valid = (depth_m >= min_m) & (depth_m <= max_m)
    return np.where(valid, np.round(depth_m * 1000.0), 0).astype(np.uint16)
