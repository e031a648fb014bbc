"""Cylinders lying on their side: fitted to the curved part of a region the flat-face
segmentation could not explain, and picked on the top line of the side.

A can poured into a tote usually ends up lying down. Its side is not a plane, so segmentation
leaves it out; here the region's points are fitted with a circle in the plane across each
candidate horizontal axis (an algebraic Kasa fit per axis, then the best axis refined), the
radius and colour are matched to the catalogued cylinders, the length along the axis is
checked, the pose is confirmed against the depth image (``depth_consistency``, the same test
as for flat faces), and the pick is the highest line of the side at the middle of the visible
length, approached straight down. A bellows cup seals there: across its lip a 66 mm can sags
2.6 mm, within the bellows' compliance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cell_core.description import ObjectModel
from perception_node.model_fit import (
    DEFAULT_SETTINGS,
    CameraView,
    FaceRectangle,
    FitSettings,
    ObjectFit,
    chroma,
    depth_consistency,
)
from perception_node.segmentation import Face


@dataclass(frozen=True)
class CylinderSettings:
    min_points: int = 80
    axis_step_deg: float = 3.0
    radius_tolerance_m: float = 0.006
    max_rms_m: float = 0.0025
    min_visible_length: float = 0.5  # of the model's height
    length_tolerance_m: float = 0.015
    min_support: float = 0.5
    max_violation: float = 0.08
    top_line_halfwidth_m: float = 0.006  # points this close to the top line must exist


DEFAULT_CYLINDER = CylinderSettings()


def _circle(u: np.ndarray, v: np.ndarray):
    """(centre_u, centre_v, radius, rms) of the least-squares circle (Kasa)."""
    design = np.stack([2 * u, 2 * v, np.ones_like(u)], axis=1)
    (cu, cv, c), *_ = np.linalg.lstsq(design, u * u + v * v, rcond=None)
    radius = float(np.sqrt(max(c + cu * cu + cv * cv, 0.0)))
    rms = float(np.sqrt(np.mean((np.hypot(u - cu, v - cv) - radius) ** 2)))
    return float(cu), float(cv), radius, rms


def _axes(theta: float):
    axis = np.array([np.cos(theta), np.sin(theta), 0.0])
    across = np.array([-np.sin(theta), np.cos(theta), 0.0])
    return axis, across


def _best_axis(points: np.ndarray, radius_m: float, settings: CylinderSettings):
    """The horizontal axis direction whose cross-section is the best circle of about
    ``radius_m``: (theta, centre_u, centre_v, radius, rms) or None."""
    up = points[:, 2]

    def fit(theta):
        _, across = _axes(theta)
        return (theta, *_circle(points @ across, up))

    def score(result):
        _, _, _, radius, rms = result
        return rms + 0.5 * abs(radius - radius_m)

    coarse = [fit(t) for t in np.radians(np.arange(0.0, 180.0, settings.axis_step_deg))]
    best = min(coarse, key=score)
    step = np.radians(settings.axis_step_deg)
    fine = [fit(best[0] + d) for d in np.linspace(-step, step, 7)]
    best = min(fine + [best], key=score)
    _, _, _, radius, rms = best
    if abs(radius - radius_m) > settings.radius_tolerance_m or rms > settings.max_rms_m:
        return None
    return best


def fit_lying_cylinder(mask: np.ndarray, points_world: np.ndarray, rgb: np.ndarray,
                       models: list[ObjectModel], view: CameraView,
                       fitting: FitSettings = DEFAULT_SETTINGS,
                       settings: CylinderSettings = DEFAULT_CYLINDER) -> ObjectFit | None:
    """The catalogued cylinder lying on its side that explains the ``mask`` pixels, or None."""
    rows, cols = np.nonzero(mask & np.all(np.isfinite(points_world), axis=-1))
    if len(rows) < settings.min_points:
        return None
    points = points_world[rows, cols]
    colour = chroma(rgb[rows, cols].mean(axis=0))
    best = None
    for model in models:
        if model.shape != "cylinder":
            continue
        if np.linalg.norm(colour - chroma(model.color_rgb)) > fitting.chroma_tolerance:
            continue
        found = _best_axis(points, model.radius_m, settings)
        if found is None:
            continue
        theta, cu, cv, radius, rms = found
        axis, across = _axes(theta)
        along = points @ axis
        low, high = np.percentile(along, [2, 98])
        visible_m = float(high - low)
        height = model.size_m[2]
        if not settings.min_visible_length * height <= visible_m <= height + \
                settings.length_tolerance_m:
            continue
        # Where the hidden part is, the depth image decides: centred, or either way out.
        spare = max(height - visible_m, 0.0) / 2
        candidates = []
        for shift in {0.0, spare, -spare}:
            middle = (low + high) / 2 + shift
            pose = _pose(axis, across, cu, cv, middle)
            support, violation = depth_consistency(model, pose, view)
            candidates.append((support - 3 * violation, support, violation, pose, middle))
        _, support, violation, pose, middle = max(candidates, key=lambda c: c[0])
        if support < settings.min_support or violation > settings.max_violation:
            continue
        visible_middle = (low + high) / 2
        top = pose[:3, 3] + np.array([0.0, 0.0, model.radius_m])
        top = top + axis * (visible_middle - middle)  # on the part the camera saw
        near_top = (np.abs(along - visible_middle) < height / 4) & \
            (np.abs(points @ across - cu) < settings.top_line_halfwidth_m)
        if not near_top.any():
            continue
        face = Face(np.stack([rows, cols], axis=1), points, np.array([0.0, 0.0, 1.0]), top,
                    rms, rgb[rows, cols].mean(axis=0), mask)
        rectangle = FaceRectangle(top, axis, across, np.array([0.0, 0.0, 1.0]), visible_m,
                                  2 * radius)
        fit = ObjectFit(model, pose, face, rectangle, face_axis=0, fitness=1.0, rmse_m=rms,
                        size_error_m=abs(radius - model.radius_m), support=support,
                        violation=violation, lying_cylinder=True)
        if best is None or support - 3 * violation > best.support - 3 * best.violation:
            best = fit
    return best


def _pose(axis: np.ndarray, across: np.ndarray, centre_u: float, centre_v: float,
          middle: float) -> np.ndarray:
    """Object frame: z along the cylinder's axis, x up, origin at its centre."""
    pose = np.eye(4)
    up = np.array([0.0, 0.0, 1.0])
    pose[:3, 0], pose[:3, 2] = up, axis
    pose[:3, 1] = np.cross(axis, up)
    pose[:3, 3] = middle * axis + centre_u * across + centre_v * up
    return pose


def top_line_tool_pose(fit: ObjectFit) -> np.ndarray:
    """Tool pose on the top line of a lying cylinder: pointing down, x along the axis."""
    tool = np.eye(4)
    tool[:3, 2] = np.array([0.0, 0.0, -1.0])
    tool[:3, 0] = fit.rectangle.long_axis_world
    tool[:3, 1] = np.cross(tool[:3, 2], tool[:3, 0])
    tool[:3, 3] = fit.rectangle.centre_world
    return tool
