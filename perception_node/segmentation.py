"""Segmentation of object faces in a bin from aligned color and depth.

Region growing in the image (the puzzle system's face finding): depth is median filtered, and
pixels inside the bin and above its floor are split wherever color changes (objects and their
differently lit faces), depth jumps, or depth is missing; each connected region is a candidate.
A region that one plane fits (SVD, one outlier-rejection pass) with a small residual is a face;
one that no plane fits (two faces joined through a gap in the edges, or a cylinder's top and
side) is split by RANSAC plane extraction (open3d ``segment_plane``), keeping each plane's
largest connected part. Only flat faces are returned: the faces a suction cup seals on.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d

from cell_core.description import BinDescription, BinPose
from cell_core.poses import invert, transform_points

MAX_PARTS = 4  # a face split into more parts than this is ragged, not touching faces


@dataclass(frozen=True)
class SegmentationSettings:
    color_edge: float = 25.0  # RGB distance between neighbours that separates regions
    depth_edge_m: float = 0.012  # 3D distance between neighbours that separates regions
    min_pixels: int = 40
    max_plane_rms_m: float = 0.002
    ransac_distance_m: float = 0.003
    max_planes_per_region: int = 4
    max_curvature_per_m: float = 8.0  # flatter than a 125 mm radius; a can's side is 30 /m
    wall_margin_m: float = 0.004  # inside the inner walls by this much
    floor_margin_m: float = 0.008  # above the floor top by this much
    # Above the rim, an object on the pile may hang out over a wall: its face is not cut there.
    overhang_m: float = 0.06
    above_rim_m: float = 0.015  # what is this far above the rim is not the wall's top


@dataclass(frozen=True)
class Face:
    pixels: np.ndarray  # (N, 2) rows, cols
    points_world: np.ndarray  # (N, 3) inliers of the plane
    normal_world: np.ndarray  # (3,) unit, pointing up (toward the camera side)
    centroid_world: np.ndarray  # (3,)
    rms_m: float
    mean_rgb: np.ndarray  # (3,)
    mask: np.ndarray  # (H, W) bool

    @property
    def mean_z_m(self) -> float:
        return float(self.centroid_world[2])


def inside_bin(points_world: np.ndarray, bin_pose: BinPose, description: BinDescription,
               settings: SegmentationSettings) -> np.ndarray:
    """(H, W) bool: inside the bin's inner walls and above its floor, or above the rim and
    at most ``overhang_m`` out over a wall."""
    local = transform_points(invert(bin_pose.matrix), points_world.reshape(-1, 3))
    local = local.reshape(points_world.shape)
    length, width, height = bin_pose.inner_size_m
    rim_z = description.floor_thickness_m + height
    with np.errstate(invalid="ignore"):
        x, y, z = np.abs(local[..., 0]), np.abs(local[..., 1]), local[..., 2]
        walls = (x < length / 2 - settings.wall_margin_m) & \
            (y < width / 2 - settings.wall_margin_m)
        overhang = (x < length / 2 + settings.overhang_m) & \
            (y < width / 2 + settings.overhang_m) & (z > rim_z + settings.above_rim_m)
        return ((walls | overhang)
                & (z > description.floor_thickness_m + settings.floor_margin_m)
                & (z < rim_z + 0.3))


def edges(points_world: np.ndarray, rgb: np.ndarray, settings: SegmentationSettings):
    """(H, W) bool: a pixel that differs from its right or lower neighbour."""
    color = rgb.astype(np.float32)
    edge = np.zeros(rgb.shape[:2], dtype=bool)
    for axis in (0, 1):
        color_step = np.linalg.norm(np.diff(color, axis=axis), axis=-1)
        with np.errstate(invalid="ignore"):
            depth_step = np.linalg.norm(np.diff(points_world, axis=axis), axis=-1)
            step = (color_step > settings.color_edge) | ~(depth_step <= settings.depth_edge_m)
        if axis == 0:
            edge[:-1] |= step
        else:
            edge[:, :-1] |= step
    return edge


def fit_plane(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """(normal up, centroid, rms, inlier mask) of a least-squares plane, refit once without
    points beyond 2.5 sigma."""
    keep = np.ones(len(points), dtype=bool)
    for _ in range(2):
        centroid = points[keep].mean(axis=0)
        _, _, vt = np.linalg.svd(points[keep] - centroid, full_matrices=False)
        normal = vt[2] if vt[2][2] >= 0 else -vt[2]
        distance = (points - centroid) @ normal
        rms = float(np.sqrt(np.mean(distance[keep] ** 2)))
        keep = np.abs(distance) < max(2.5 * rms, 1e-4)
    return normal, centroid, rms, keep


def plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit axes spanning the plane of unit ``normal`` (right-handed with it)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def curvature_per_m(points: np.ndarray, normal: np.ndarray, centroid: np.ndarray) -> float:
    """Largest principal curvature [1/m] of a quadric height field fitted over the plane: ~0
    for a flat face, 1/r for a cylinder's side of radius r."""
    e1, e2 = plane_basis(normal)
    relative = points - centroid
    x, y, h = relative @ e1, relative @ e2, relative @ normal
    design = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=1)
    (a, b, c, *_), *_ = np.linalg.lstsq(design, h, rcond=None)
    return float(np.max(np.abs(np.linalg.eigvalsh(np.array([[2 * a, b], [b, 2 * c]])))))


def _face(points_world, rgb, mask, settings) -> Face | None:
    rows, cols = np.nonzero(mask)
    points = points_world[rows, cols]
    normal, centroid, rms, keep = fit_plane(points)
    if rms > settings.max_plane_rms_m or keep.sum() < settings.min_pixels:
        return None
    if curvature_per_m(points[keep], normal, centroid) > settings.max_curvature_per_m:
        return None  # a patch of a curved surface (a cylinder's side), not a flat face
    return Face(np.stack([rows, cols], axis=1)[keep], points[keep], normal,
                points[keep].mean(axis=0), rms, rgb[rows, cols].mean(axis=0), mask)


def _largest_component(mask: np.ndarray) -> np.ndarray:
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8),
                                                              connectivity=4)
    if count <= 1:
        return np.zeros_like(mask)
    return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def _split_planes(points_world, rgb, mask, settings) -> list[Face]:
    faces = []
    remaining = mask.copy()
    for _ in range(settings.max_planes_per_region):
        rows, cols = np.nonzero(remaining)
        if len(rows) < settings.min_pixels:
            break
        cloud = open3d.geometry.PointCloud(
            open3d.utility.Vector3dVector(points_world[rows, cols]))
        _, inliers = cloud.segment_plane(settings.ransac_distance_m, 3, 200)
        plane = np.zeros_like(mask)
        plane[rows[inliers], cols[inliers]] = True
        part = _largest_component(plane)
        if part.sum() < settings.min_pixels:
            break
        face = _face(points_world, rgb, part, settings)
        if face is not None:
            faces.append(face)
        remaining &= ~part
    return faces


def split_at_necks(face: Face, points_world: np.ndarray, rgb: np.ndarray,
                   settings: SegmentationSettings = SegmentationSettings(),
                   core_share: float = 0.6) -> list[Face]:
    """A face that is two or more touching faces of one height and colour (two jars' lids
    side by side, seed 13) split where it narrows: the cores of the face's distance transform
    (above ``core_share`` of its maximum) seed one part each, and every pixel goes to the
    nearest core. A box's face has one core (the ridge along its middle) and is not split;
    the result is then empty, as it is where a part is too small or not flat."""
    # In the face's bounding box (with a margin for the closing), not the whole image.
    top, left = np.maximum(face.pixels.min(axis=0) - 2, 0)
    bottom, right = np.minimum(face.pixels.max(axis=0) + 3, face.mask.shape[:2])
    mask = np.zeros((bottom - top, right - left), dtype=np.uint8)
    mask[face.pixels[:, 0] - top, face.pixels[:, 1] - left] = 1
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    inside_px = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
    cores = (inside_px > core_share * float(inside_px.max())).astype(np.uint8)
    count, labels = cv2.connectedComponents(cores, connectivity=8)
    if not 3 <= count <= MAX_PARTS + 1:  # background and one core, or a ragged region
        return []
    to_core = np.stack([cv2.distanceTransform((labels != k).astype(np.uint8), cv2.DIST_L2, 5)
                        for k in range(1, count)])
    nearest = 1 + np.argmin(to_core, axis=0)
    parts = []
    for k in range(1, count):
        part = np.zeros(face.mask.shape, dtype=bool)
        part[top:bottom, left:right] = (mask > 0) & (nearest == k)
        if part.sum() < settings.min_pixels:
            return []
        found = _face(points_world, rgb, part, settings)
        if found is None:
            return []
        parts.append(found)
    return parts


def segment_faces(points_world: np.ndarray, rgb: np.ndarray, bin_pose: BinPose,
                  description: BinDescription,
                  settings: SegmentationSettings = SegmentationSettings()) -> list[Face]:
    """Flat faces in the bin. ``points_world`` should come from median-filtered depth."""
    return segment_regions(points_world, rgb, bin_pose, description, settings)[0]


def segment_regions(points_world: np.ndarray, rgb: np.ndarray, bin_pose: BinPose,
                    description: BinDescription,
                    settings: SegmentationSettings = SegmentationSettings(),
                    min_unexplained_px: int = 80) -> tuple[list[Face], list[np.ndarray]]:
    """Flat faces, and the parts of regions no flat face explains (each the largest connected
    part left, at least ``min_unexplained_px``): curved surfaces, such as a cylinder's side."""
    open3d.utility.random.seed(0)  # RANSAC: one frame, one answer
    valid = np.all(np.isfinite(points_world), axis=-1)
    region = valid & inside_bin(points_world, bin_pose, description, settings)
    region &= ~edges(points_world, rgb, settings)
    count, labels = cv2.connectedComponents(region.astype(np.uint8), connectivity=4)
    faces, unexplained = [], []
    for label in range(1, count):
        mask = labels == label
        if mask.sum() < settings.min_pixels:
            continue
        face = _face(points_world, rgb, mask, settings)
        found = [face] if face is not None else _split_planes(points_world, rgb, mask,
                                                              settings)
        faces.extend(found)
        left = mask.copy()
        for explained in found:
            left[explained.pixels[:, 0], explained.pixels[:, 1]] = False
        left = cv2.morphologyEx(left.astype(np.uint8), cv2.MORPH_OPEN,
                                np.ones((3, 3), np.uint8)).astype(bool)
        part = _largest_component(left)
        if part.sum() >= min_unexplained_px:
            unexplained.append(part)
    return faces, unexplained
