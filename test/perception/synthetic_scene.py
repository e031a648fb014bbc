"""Analytic RGB-D images for perception unit tests: rays cast from a pinhole camera onto boxes
(table, bin walls and floor, objects), no simulator and no ROS. Depth is exact (optionally with
Gaussian noise); color is the box color shaded by the face normal, as a renderer would."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cell_core.description import bin_box_shapes
from cell_core.poses import matrix_from_xyz_rpy

LIGHT = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])


@dataclass(frozen=True)
class Box:
    pose_world: np.ndarray  # (4, 4) centre and axes
    half_m: np.ndarray  # (3,)
    rgb: tuple[float, float, float]  # 0..1


def ray_box(origin, directions, box: Box):
    """Distance along each ray to the box (inf: miss) and the world normal there."""
    rotation, centre = box.pose_world[:3, :3], box.pose_world[:3, 3]
    o = (origin - centre) @ rotation
    d = directions @ rotation
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-box.half_m - o) / d
        t2 = (box.half_m - o) / d
    near = np.minimum(t1, t2)
    far = np.maximum(t1, t2)
    t_near = np.max(near, axis=1)
    t_far = np.min(far, axis=1)
    hit = (t_far >= np.maximum(t_near, 0.0)) & (t_near > 0)
    axis = np.argmax(near, axis=1)
    normal_local = np.zeros_like(d)
    rows = np.arange(len(d))
    normal_local[rows, axis] = -np.sign(d[rows, axis])
    return np.where(hit, t_near, np.inf), normal_local @ rotation.T


@dataclass(frozen=True)
class Cylinder:
    pose_world: np.ndarray  # (4, 4) centre, z along the axis
    radius_m: float
    half_height_m: float
    rgb: tuple[float, float, float]


def ray_cylinder(origin, directions, cylinder: Cylinder):
    """Distance along each ray to the capped cylinder (inf: miss) and the world normal."""
    rotation, centre = cylinder.pose_world[:3, :3], cylinder.pose_world[:3, 3]
    o = (origin - centre) @ rotation
    d = directions @ rotation
    r, h = cylinder.radius_m, cylinder.half_height_m
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (o[0] * d[:, 0] + o[1] * d[:, 1])
    c = o[0] ** 2 + o[1] ** 2 - r * r
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = b * b - 4 * a * c
        t_side = (-b - np.sqrt(np.where(disc >= 0, disc, np.nan))) / (2 * a)
        z_side = o[2] + t_side * d[:, 2]
        side_ok = (disc >= 0) & (t_side > 0) & (np.abs(z_side) <= h)
        t_caps = np.stack([(h - o[2]) / d[:, 2], (-h - o[2]) / d[:, 2]], axis=1)
    t_caps = np.where(np.isfinite(t_caps) & (t_caps > 0), t_caps, np.inf)
    radial = np.stack([(o[0] + t_caps[:, k] * d[:, 0]) ** 2 + (o[1] + t_caps[:, k] * d[:, 1]) ** 2
                       for k in range(2)], axis=1)
    t_caps = np.where(radial <= r * r, t_caps, np.inf)
    t_cap = np.min(t_caps, axis=1)
    t = np.where(side_ok, t_side, np.inf)
    use_cap = t_cap < t
    t = np.where(use_cap, t_cap, t)
    point = o + t[:, None] * d
    normal_local = np.zeros_like(d)
    normal_local[:, 0] = point[:, 0] / r
    normal_local[:, 1] = point[:, 1] / r
    normal_local[use_cap] = 0.0
    normal_local[use_cap, 2] = np.sign(point[use_cap, 2])
    normal_local = np.nan_to_num(normal_local)
    return t, normal_local @ rotation.T


def object_cylinder(model, position, rpy) -> Cylinder:
    return Cylinder(matrix_from_xyz_rpy(position, rpy), model.radius_m, model.size_m[2] / 2,
                    model.color_rgb)


def render(camera, boxes: list, noise_m: float = 0.0, seed: int = 0):
    """(rgb uint8 (H, W, 3), depth [m] (H, W), 0 = nothing) seen by a CameraDescription."""
    k = camera.camera_matrix
    pose = camera.extrinsics.matrix
    u, v = np.meshgrid(np.arange(camera.width_px), np.arange(camera.height_px))
    optical = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones(u.shape)],
                       axis=-1).reshape(-1, 3)
    directions = optical @ pose[:3, :3].T  # unnormalized: t is the optical z
    best_t = np.full(len(directions), np.inf)
    color = np.zeros((len(directions), 3))
    for box in boxes:
        intersect = ray_cylinder if isinstance(box, Cylinder) else ray_box
        t, normal = intersect(pose[:3, 3], directions, box)
        closer = t < best_t
        best_t[closer] = t[closer]
        shade = 0.55 + 0.45 * np.abs(normal[closer] @ LIGHT)
        color[closer] = np.outer(shade, box.rgb)
    depth = np.where(np.isfinite(best_t), best_t, 0.0)
    if noise_m > 0:
        rng = np.random.default_rng(seed)
        depth = np.where(depth > 0, depth + rng.normal(0.0, noise_m, depth.shape), 0.0)
    shape = (camera.height_px, camera.width_px)
    return (np.clip(color * 255, 0, 255).astype(np.uint8).reshape(*shape, 3),
            depth.reshape(shape))


def bin_boxes(cell, name: str, bin_pose) -> list[Box]:
    description = cell.bins[name]
    boxes = []
    for half, centre in bin_box_shapes(bin_pose, description.wall_thickness_m,
                                       description.floor_thickness_m):
        local = matrix_from_xyz_rpy(centre, (0.0, 0.0, 0.0))
        boxes.append(Box(bin_pose.matrix @ local, np.array(half), (0.35, 0.45, 0.55)))
    return boxes


def table_box(cell) -> Box:
    size = np.array(cell.table.size_m)
    pose = matrix_from_xyz_rpy((*cell.table.center_xy_m, -size[2] / 2), (0.0, 0.0, 0.0))
    return Box(pose, size / 2, (0.78, 0.74, 0.68))


def object_box(model, position, rpy) -> Box:
    return Box(matrix_from_xyz_rpy(position, rpy), np.array(model.size_m) / 2, model.color_rgb)
