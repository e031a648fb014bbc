"""Pick points (the warehouse pipeline): on a registered object's flat face, the point with a
flat neighbourhood as large as the cup, closest to the face centre (less torque on the seal),
approached along the face normal.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from perception_node.model_fit import ObjectFit, face_rectangle

SEEN_SHORT_OF_LIP_M = 0.002  # a narrow face seen this much narrower than the lip is let be [m]


@dataclass(frozen=True)
class Pick:
    fit: ObjectFit
    tool_pose_world: np.ndarray  # (4, 4): tool z along -normal (into the face), at the face
    clearance_m: float  # flat face around the pick point, radius [m]
    offset_from_centre_m: float


def pick_on_face(fit: ObjectFit, camera_position_world: np.ndarray, focal_px: float,
                 cup_radius_m: float, margin_m: float = 0.004) -> Pick | None:
    """None when no point of the face has the cup's flat neighbourhood."""
    face = fit.face
    mask = np.zeros(face.mask.shape, dtype=np.uint8)
    mask[face.pixels[:, 0], face.pixels[:, 1]] = 1
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    distance_px = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
    metres_per_px = np.linalg.norm(face.centroid_world - camera_position_world) / focal_px
    # Foreshortening: a tilted face looks narrower across its tilt.
    cos_tilt = abs(float(face.normal_world @ (camera_position_world - face.centroid_world))
                   / np.linalg.norm(camera_position_world - face.centroid_world))
    needed_px = (cup_radius_m + margin_m) / (metres_per_px / max(cos_tilt, 0.3))
    rows, cols = np.nonzero(distance_px >= needed_px)
    centre = fit.rectangle.centre_world
    if len(rows) == 0:
        return _on_narrow_face(fit, cup_radius_m)
    points = np.zeros((len(rows), 3))
    index = {tuple(p): k for k, p in enumerate(face.pixels.tolist())}
    known = np.array([index.get((r, c), -1) for r, c in zip(rows, cols, strict=True)])
    rows, cols, known = rows[known >= 0], cols[known >= 0], known[known >= 0]
    if len(known) == 0:
        return None
    points = face.points_world[known]
    n = face.normal_world
    on_plane = points - np.outer((points - centre) @ n, n)
    best = int(np.argmin(np.linalg.norm(on_plane - centre, axis=1)))
    position = on_plane[best]
    clearance = float(distance_px[rows[best], cols[best]] * metres_per_px)
    return Pick(fit, _tool_on_face(fit, position), clearance,
                float(np.linalg.norm(position - centre)))


def side_pick(fit: ObjectFit, tool_pose_world: np.ndarray) -> Pick:
    """A pick on a curved side (a lying cylinder's top line): clearance half its length."""
    return Pick(fit, tool_pose_world, fit.rectangle.long_m / 2, 0.0)


def _tool_on_face(fit: ObjectFit, position_world: np.ndarray) -> np.ndarray:
    tool = np.eye(4)
    z_axis = -fit.face.normal_world
    x_axis = fit.rectangle.long_axis_world
    tool[:3, 0] = x_axis
    tool[:3, 1] = np.cross(z_axis, x_axis)
    tool[:3, 2] = z_axis
    tool[:3, 3] = position_world
    return tool


def _on_narrow_face(fit: ObjectFit, cup_radius_m: float, spare_m: float = 0.002,
                    seen_short_of_lip_m: float = SEEN_SHORT_OF_LIP_M) -> Pick | None:
    """A face only a little wider than the cup (a soap bar on its side) loses a pixel or two to
    edges in the image, so no pixel clears the cup plus margin. A confirmed fit knows the
    face's real size: when the model face is wider than the lip with ``spare_m`` to spare,
    and the face seen is no narrower than the lip less ``seen_short_of_lip_m`` (its edges'
    pixels), the fitted face's centre is the pick, its clearance half the side.

    Where less of its width is seen, a wall or a taller neighbour hides the rest, and where
    the fit puts the face across its width is a guess: a soap bar by a wall, 26 mm of its 35
    seen, was fitted 8 mm off and the lip found no seal three times (seed 1048). Over the
    first looks of seeds 1000-1049, every narrow face whose seen width was 30 mm or more had
    the lip's rim on it; the two seen narrower (26 and 16 mm) had it off the edge."""
    if not fit.confident:
        return None
    face_sides = [v for axis, v in enumerate(fit.model.size_m) if axis != fit.face_axis]
    narrowest_m = min(min(face_sides), fit.rectangle.short_m)
    if narrowest_m < 2 * cup_radius_m + spare_m:
        return None
    if face_rectangle(fit.face).short_m < 2 * cup_radius_m - seen_short_of_lip_m:
        return None
    return Pick(fit, _tool_on_face(fit, fit.rectangle.centre_world), narrowest_m / 2, 0.0)
