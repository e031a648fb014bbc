"""6D pose from a flat face and the catalogue: which object, where, how turned.

The face's points are expressed in its plane and OpenCV's ``minAreaRect`` gives the face
rectangle (the puzzle system's face-centre algorithm). The rectangle's sides and the face color
are matched against every face of every catalogued model (a box has three face sizes, a
cylinder's flat faces are its two discs); the match fixes which object axis is the face normal
and which is the long side, and the object centre lies half the remaining extent behind the face.
Open3d point-to-plane ICP then refines the pose against the model's surface, and the fit's
fitness and inlier RMSE are reported; poor fits are rejected.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d

from cell_core.description import ObjectModel
from perception_node.segmentation import Face


@dataclass(frozen=True)
class FitSettings:
    size_tolerance_m: float = 0.012  # face sides within this of the model's
    chroma_tolerance: float = 0.07  # distance of normalized rgb from the catalogue color
    icp_max_distance_m: float = 0.006
    min_fitness: float = 0.6
    max_icp_rmse_m: float = 0.004


@dataclass(frozen=True)
class FaceRectangle:
    centre_world: np.ndarray  # (3,)
    long_axis_world: np.ndarray  # (3,) unit, in the face plane
    short_axis_world: np.ndarray
    normal_world: np.ndarray
    long_m: float
    short_m: float


@dataclass(frozen=True)
class ObjectFit:
    model: ObjectModel
    pose_world: np.ndarray  # (4, 4) T_world_object (object frame: centre of mass, size axes)
    face: Face
    rectangle: FaceRectangle
    face_axis: int  # object axis along the face normal
    fitness: float
    rmse_m: float
    size_error_m: float


def plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(normal, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def face_rectangle(face: Face) -> FaceRectangle:
    n = face.normal_world
    e1, e2 = plane_basis(n)
    relative = face.points_world - face.centroid_world
    flat = np.stack([relative @ e1, relative @ e2], axis=1).astype(np.float32)
    (cx, cy), (w, h), angle_deg = cv2.minAreaRect(flat)
    angle = np.radians(angle_deg)
    u2 = np.array([np.cos(angle), np.sin(angle)])
    if w < h:
        w, h = h, w
        u2 = np.array([-u2[1], u2[0]])
    long_axis = u2[0] * e1 + u2[1] * e2
    centre = face.centroid_world + cx * e1 + cy * e2
    return FaceRectangle(centre, long_axis, np.cross(n, long_axis), n, float(w), float(h))


def chroma(rgb) -> np.ndarray:
    rgb = np.asarray(rgb, dtype=float)
    return rgb / max(float(rgb.sum()), 1e-9)


def _candidate_faces(model: ObjectModel):
    """(long side, short side, face axis, long axis, short axis) of each flat face."""
    sx, sy, sz = model.size_m
    if model.shape == "cylinder":
        return [(sx, sx, 2, 0, 1)]
    faces = []
    for k in range(3):
        i, j = [a for a in range(3) if a != k]
        if model.size_m[i] < model.size_m[j]:
            i, j = j, i
        faces.append((model.size_m[i], model.size_m[j], k, i, j))
    return faces


def surface_samples(model: ObjectModel, spacing_m: float = 0.004) -> np.ndarray:
    """Points on the model's surface in its own frame (for ICP)."""
    half = np.array(model.size_m) / 2
    points = []
    if model.shape == "box":
        for k in range(3):
            i, j = [a for a in range(3) if a != k]
            a = np.arange(-half[i], half[i] + 1e-9, spacing_m)
            b = np.arange(-half[j], half[j] + 1e-9, spacing_m)
            ga, gb = np.meshgrid(a, b)
            for sign in (-1, 1):
                p = np.zeros((ga.size, 3))
                p[:, i], p[:, j], p[:, k] = ga.ravel(), gb.ravel(), sign * half[k]
                points.append(p)
    else:
        r = model.radius_m
        for z in (-half[2], half[2]):
            rr, tt = np.meshgrid(np.arange(0, r + 1e-9, spacing_m),
                                 np.linspace(0, 2 * np.pi, 64, endpoint=False))
            points.append(np.stack([rr.ravel() * np.cos(tt.ravel()),
                                    rr.ravel() * np.sin(tt.ravel()),
                                    np.full(rr.size, z)], axis=1))
        zz, tt = np.meshgrid(np.arange(-half[2], half[2] + 1e-9, spacing_m),
                             np.linspace(0, 2 * np.pi, int(2 * np.pi * r / spacing_m)))
        points.append(np.stack([r * np.cos(tt.ravel()), r * np.sin(tt.ravel()), zz.ravel()],
                               axis=1))
    return np.concatenate(points)


def _initial_pose(rect: FaceRectangle, model: ObjectModel, face_axis, long_axis, short_axis):
    rotation = np.zeros((3, 3))
    rotation[:, face_axis] = rect.normal_world
    rotation[:, long_axis] = rect.long_axis_world
    rotation[:, short_axis] = rect.short_axis_world
    if np.linalg.det(rotation) < 0:
        rotation[:, short_axis] *= -1
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = rect.centre_world - rect.normal_world * model.size_m[face_axis] / 2
    return pose


def fit_face(face: Face, models, scene_points_world: np.ndarray,
             settings: FitSettings = FitSettings()) -> ObjectFit | None:
    """The best catalogue match for a face, refined by ICP against the scene points near it;
    None when no model matches or the fit is poor."""
    rect = face_rectangle(face)
    observed = chroma(face.mean_rgb)
    best = None
    for model in models:
        if np.linalg.norm(observed - chroma(model.color_rgb)) > settings.chroma_tolerance:
            continue
        for long_m, short_m, k, i, j in _candidate_faces(model):
            error = max(abs(long_m - rect.long_m), abs(short_m - rect.short_m))
            if error <= settings.size_tolerance_m and (best is None or error < best[0]):
                best = (error, model, k, i, j)
    if best is None:
        return None
    error, model, k, i, j = best
    pose = _initial_pose(rect, model, k, i, j)
    pose, fitness, rmse = _refine(pose, model, scene_points_world, settings)
    if fitness < settings.min_fitness or rmse > settings.max_icp_rmse_m:
        return None
    return ObjectFit(model, pose, face, rect, k, fitness, rmse, error)


def _refine(pose: np.ndarray, model: ObjectModel, scene_points_world: np.ndarray,
            settings: FitSettings):
    """Point-to-plane ICP of the scene points inside the object's box (at the initial pose,
    1 cm larger) onto the model's surface; fitness is the share of those points that found
    the surface within ``icp_max_distance_m``."""
    local = (scene_points_world - pose[:3, 3]) @ pose[:3, :3]
    inside = np.all(np.abs(local) < np.array(model.size_m) / 2 + 0.01, axis=1)
    if inside.sum() < 30:
        return pose, 0.0, float("inf")
    source = open3d.geometry.PointCloud(open3d.utility.Vector3dVector(local[inside]))
    target = open3d.geometry.PointCloud(open3d.utility.Vector3dVector(surface_samples(model)))
    target.estimate_normals(open3d.geometry.KDTreeSearchParamHybrid(radius=0.01, max_nn=12))
    result = open3d.pipelines.registration.registration_icp(
        source, target, settings.icp_max_distance_m, np.eye(4),
        open3d.pipelines.registration.TransformationEstimationPointToPlane(),
        open3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=30))
    # result maps scene (in the initial object frame) to the model: T_object_initial.
    refined = pose @ np.linalg.inv(result.transformation)
    return refined, float(result.fitness), float(result.inlier_rmse)
