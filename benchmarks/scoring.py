"""Scoring perception against ground truth: used by ./cell bench perception and the tests.

Evaluation only: these functions read the simulator's (or a synthetic scene's) true poses.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial.transform import Rotation

ON_FACE_TOLERANCE_M = 0.006
# A top face turns up: its normal within 60 deg of vertical. Every box has one (the most upward
# face of a box is never more than 54.7 deg from vertical); a cylinder lying on its side has none.
TOP_FACE_MIN_UP = 0.5


def box_symmetries(size_m) -> list[np.ndarray]:
    """Proper rotations that map the box onto itself (axis permutations with signs among
    equal extents)."""
    size = np.round(np.asarray(size_m), 6)
    result = []
    for permutation in itertools.permutations(range(3)):
        if not np.allclose(size[list(permutation)], size):
            continue
        for signs in itertools.product((1, -1), repeat=3):
            matrix = np.zeros((3, 3))
            for row, column in enumerate(permutation):
                matrix[row, column] = signs[row]
            if np.linalg.det(matrix) > 0:
                result.append(matrix)
    return result


def rotation_error_deg(model, estimated: np.ndarray, truth: np.ndarray) -> float:
    if model.shape == "cylinder":  # symmetric about its axis and end for end
        cosine = abs(float(estimated[:, 2] @ truth[:, 2]))
        return float(np.degrees(np.arccos(np.clip(cosine, -1, 1))))
    return min(float(np.degrees(Rotation.from_matrix(estimated @ s @ truth.T).magnitude()))
               for s in box_symmetries(model.size_m))


def top_face_visible_fraction(model, pose, mask_pixels_world, camera, camera_pose) -> float:
    """Visible share of the object's most upward face: its mask pixels on that face over the
    pixels the whole face would cover from this camera."""
    rotation, centre = pose[:3, :3], pose[:3, 3]
    half = np.array(model.size_m) / 2
    if model.shape == "cylinder":
        k = 2
        area = np.pi * model.radius_m**2
    else:
        k = int(np.argmax(np.abs(rotation[2, :])))
        i, j = [a for a in range(3) if a != k]
        area = model.size_m[i] * model.size_m[j]
    normal = rotation[:, k] * np.sign(rotation[2, k] or 1.0)
    if normal[2] < TOP_FACE_MIN_UP:
        return 0.0  # its flat faces all face sideways (a cylinder on its side): no top face
    face_centre = centre + normal * half[k]
    if len(mask_pixels_world):
        on_face = np.abs((mask_pixels_world - face_centre) @ normal) < 0.006
        visible = int(on_face.sum())
    else:
        visible = 0
    view = camera_pose[:3, 3] - face_centre
    distance = float(np.linalg.norm(view))
    cosine = abs(float(normal @ view)) / distance
    expected = area * cosine / (distance / camera.fx_px) ** 2
    return visible / max(expected, 1.0)


def pick_on_face(model, pose, tool_pose, cup_radius_m) -> bool:
    """The pick lies on a surface of the object the cup seals on: a flat face with the lip
    inside it, or a cylinder's side approached square to it."""
    local = pose[:3, :3].T @ (tool_pose[:3, 3] - pose[:3, 3])
    half = np.array(model.size_m) / 2
    if model.shape == "cylinder":
        on_end = abs(abs(local[2]) - half[2]) < ON_FACE_TOLERANCE_M
        if on_end and np.hypot(local[0], local[1]) + cup_radius_m <= half[0] + 0.002:
            return True
        # On the side (a cylinder lying down), the lip inside the length, approached along the
        # surface normal: the bellows conforms to the curvature there.
        radial = np.array([local[0], local[1], 0.0])
        on_side = abs(np.linalg.norm(radial) - model.radius_m) < ON_FACE_TOLERANCE_M
        normal = pose[:3, :3] @ (radial / max(np.linalg.norm(radial), 1e-9))
        square = float(-tool_pose[:3, 2] @ normal) > np.cos(np.radians(15.0))
        return bool(on_side and square and abs(local[2]) + cup_radius_m <= half[2] + 0.002)
    for k in range(3):
        if abs(abs(local[k]) - half[k]) < ON_FACE_TOLERANCE_M:
            others = [a for a in range(3) if a != k]
            if all(abs(local[a]) + cup_radius_m <= half[a] + 0.002 for a in others):
                return True
    return False
