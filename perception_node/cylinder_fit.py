"""Cylinders lying on their side: fitted to the curved part of a region the flat-face
segmentation could not explain, and picked on the top line of the side.

A can poured into a tote usually ends up lying down. Its side is not a plane, so segmentation
leaves it out; here the region's points are fitted with a circle in the plane across each
candidate axis (an algebraic Kasa fit per axis, then the best axis refined), the radius and
colour are matched to the catalogued cylinders, the length along the axis is checked, the pose
is confirmed against the depth image (``depth_consistency``, the same test as for flat faces),
and the pick is the highest line of the side at the middle of the visible length, approached
square to the side. The axes tried lean up to ``max_tilt_deg`` from level: a cylinder lying
on the pile, one end on what is under it, is not level (at seed 15 a jar lay 13 deg from
level on top of the pile; fitted about level axes only, its side was no circle, it was never
picked, and it rolled out of the bin when what it lay on was lifted). A bellows cup seals on
the top line: across its lip a 66 mm can sags 2.6 mm, within the bellows' compliance.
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
    axis_step_deg: float = 6.0  # the coarse axis search's step, refined three times by 3
    max_tilt_deg: float = 21.0  # the axis leans at most this from level
    coarse_points: int = 200  # the coarse axis search fits at most this many points
    fine_points: int = 1500  # ... and its refinement this many
    radius_tolerance_m: float = 0.006
    max_rms_m: float = 0.0025
    min_visible_length: float = 0.5  # of the model's height
    length_tolerance_m: float = 0.015
    min_support: float = 0.5
    max_violation: float = 0.08
    top_line_halfwidth_m: float = 0.006  # points this close to the top line must exist


DEFAULT_CYLINDER = CylinderSettings()
RIDGE = 1e-12  # added to the circle fits' normal equations


def _circles(u: np.ndarray, v: np.ndarray):
    """(centre_u, centre_v, radius, rms), each (K,), of the least-squares circle (Kasa) through
    each column of the (N, K) coordinates: the normal equations, solved for every column at
    once."""
    n = u.shape[0]
    w = u * u + v * v
    su, sv, sw = u.sum(axis=0), v.sum(axis=0), w.sum(axis=0)
    suu, suv, svv = (u * u).sum(axis=0), (u * v).sum(axis=0), (v * v).sum(axis=0)
    normal = np.stack([np.stack([4 * suu, 4 * suv, 2 * su], -1),
                       np.stack([4 * suv, 4 * svv, 2 * sv], -1),
                       np.stack([2 * su, 2 * sv, np.full_like(su, n)], -1)], axis=-2)
    rhs = np.stack([2 * (u * w).sum(axis=0), 2 * (v * w).sum(axis=0), sw], axis=-1)
    normal = normal + RIDGE * np.eye(3)  # points on one line: a poor circle, not an error
    cu, cv, c = np.linalg.solve(normal, rhs[..., None])[..., 0].T
    radius = np.sqrt(np.maximum(c + cu * cu + cv * cv, 0.0))
    rms = np.sqrt(np.mean((np.hypot(u - cu, v - cv) - radius) ** 2, axis=0))
    return cu, cv, radius, rms


def _axes(theta, tilt=0.0):
    """(axis, across, up), each (..., 3), for axes ``theta`` from world x about z, leaning
    ``tilt`` up from level (scalars or arrays): across is level, up is square to both (the top
    line's normal)."""
    theta, tilt = np.broadcast_arrays(np.asarray(theta, float), np.asarray(tilt, float))
    c, s, ct, st = np.cos(theta), np.sin(theta), np.cos(tilt), np.sin(tilt)
    axis = np.stack([ct * c, ct * s, st], axis=-1)
    across = np.stack([-s, c, np.zeros_like(c)], axis=-1)
    up = np.stack([-st * c, -st * s, ct], axis=-1)  # axis x across
    return axis, across, up


def _best_axis(points: np.ndarray, radius_m: float, settings: CylinderSettings):
    """The axis direction (at most ``max_tilt_deg`` from level) whose cross-section is the
    best circle of about ``radius_m``: (theta, tilt, centre_across, centre_up, radius, rms) or
    None. Coarse on a subsample of the points, then refined on a larger one."""
    mean = points.mean(axis=0)
    centred = points - mean  # the normal equations stay well conditioned

    def best(on, thetas, tilts):
        _, across, up = (a.T for a in _axes(thetas, tilts))
        cu, cv, radius, rms = _circles(on @ across, on @ up)
        i = int(np.argmin(rms + 0.5 * np.abs(radius - radius_m)))
        return (float(thetas[i]), float(tilts[i]), float(cu[i] + mean @ across[:, i]),
                float(cv[i] + mean @ up[:, i]), float(radius[i]), float(rms[i]))

    step = np.radians(settings.axis_step_deg)
    limit = np.radians(settings.max_tilt_deg)
    thetas, tilts = np.meshgrid(np.arange(0.0, np.pi, step),
                                np.arange(-limit, limit + 1e-9, step), indexing="ij")
    found = best(centred[::max(1, len(points) // settings.coarse_points)], thetas.ravel(),
                 tilts.ravel())
    fine_on = centred[::max(1, len(points) // settings.fine_points)]
    for _ in range(3):  # refine about the best, each time on a finer step
        d_theta, d_tilt = np.meshgrid(np.linspace(-step, step, 7), np.linspace(-step, step, 7),
                                      indexing="ij")
        found = best(fine_on, found[0] + d_theta.ravel(),
                     np.clip(found[1] + d_tilt.ravel(), -limit, limit))
        step /= 3
    *_, radius, rms = found
    if abs(radius - radius_m) > settings.radius_tolerance_m or rms > settings.max_rms_m:
        return None
    return found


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
        theta, tilt, cu, cv, radius, rms = found
        axis, across, up = _axes(theta, tilt)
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
            pose = _pose(axis, across, up, cu, cv, middle)
            support, violation = depth_consistency(model, pose, view)
            candidates.append((support - 3 * violation, support, violation, pose, middle))
        _, support, violation, pose, middle = max(candidates, key=lambda c: c[0])
        if support < settings.min_support or violation > settings.max_violation:
            continue
        visible_middle = (low + high) / 2
        top = pose[:3, 3] + up * model.radius_m
        top = top + axis * (visible_middle - middle)  # on the part the camera saw
        near_top = (np.abs(along - visible_middle) < height / 4) & \
            (np.abs(points @ across - cu) < settings.top_line_halfwidth_m)
        if not near_top.any():
            continue
        face = Face(np.stack([rows, cols], axis=1), points, up, top, rms,
                    rgb[rows, cols].mean(axis=0), mask)
        rectangle = FaceRectangle(top, axis, across, up, visible_m, 2 * radius)
        fit = ObjectFit(model, pose, face, rectangle, face_axis=0, fitness=1.0, rmse_m=rms,
                        size_error_m=abs(radius - model.radius_m), support=support,
                        violation=violation, lying_cylinder=True)
        if best is None or support - 3 * violation > best.support - 3 * best.violation:
            best = fit
    return best


def _pose(axis: np.ndarray, across: np.ndarray, up: np.ndarray, centre_across: float,
          centre_up: float, middle: float) -> np.ndarray:
    """Object frame: z along the cylinder's axis, x ``up`` (square to it), origin at its
    centre."""
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 2] = up, axis
    pose[:3, 1] = np.cross(axis, up)
    pose[:3, 3] = middle * axis + centre_across * across + centre_up * up
    return pose


def top_line_tool_pose(fit: ObjectFit) -> np.ndarray:
    """Tool pose on the top line of a lying cylinder: square to the side (pointing down where
    the cylinder lies level), x along the axis."""
    tool = np.eye(4)
    tool[:3, 2] = -fit.rectangle.normal_world
    tool[:3, 0] = fit.rectangle.long_axis_world
    tool[:3, 1] = np.cross(tool[:3, 2], tool[:3, 0])
    tool[:3, 3] = fit.rectangle.centre_world
    return tool
