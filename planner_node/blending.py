"""Rounded corners of a joint path made of pieces (straight tool lines, a joint move).

No rclpy. A path that stops at each of its corners loses the deceleration and acceleration of
every stop; an industrial controller takes such a corner "approximately" instead (KUKA's
C_DIS, a UR blend radius, Pilz's blend radius): the tool leaves the first piece at most
``blend_m`` of tool travel before the corner and joins the next as far after it, on a curve
between. Here the curve is a quadratic Bezier in joint space with the corner's
configuration as its control point: it starts along the first piece and ends along the next,
so the joint path stays C1 and can be timed in one go without a stop. A corner is left sharp
(the caller stops there) where a piece is too short to give any of its length to it, or where
the rounded tool path would stray more than ``blend_m`` from the corner. The caller checks the
timed result for collisions as it checks any trajectory.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

PIECE_SHARE = 0.4  # at most this share of a piece's tool travel goes into each rounded corner
BEZIER_STEP_RAD = 0.005  # largest joint step between samples of a rounded corner
# The curve's ends lie between two IK samples (straight in joint space, not quite in the
# tool's space): this much [m] beyond blend_m is that, not a stray curve.
STRAY_SLACK_M = 1e-4


@dataclass(frozen=True)
class RoundedPath:
    positions_rad: np.ndarray  # (N, dof)
    # Indices into positions_rad of the corners left sharp (the path stops there), in order
    sharp_indices: tuple[int, ...]
    rounded: int  # how many corners were rounded


def round_corners(positions_rad: np.ndarray, corner_indices, tool_xyz: Callable,
                  blend_m: float) -> RoundedPath:
    """``positions_rad`` (N, dof): the pieces end to end, sampled finely enough that straight
    joint-space steps between samples stand for the path (a straight tool line at its IK
    steps); ``corner_indices``: the samples where one piece ends and the next begins;
    ``tool_xyz(q)``: the tool's position [m] (forward kinematics). Each corner is replaced by a
    rounded one within ``blend_m`` of tool travel on either side, or left sharp."""
    positions = np.asarray(positions_rad, dtype=float)
    corners = sorted(int(c) for c in corner_indices if 0 < int(c) < len(positions) - 1)
    if blend_m <= 0.0 or not corners:
        return RoundedPath(positions, tuple(corners), 0)
    xyz = np.array([tool_xyz(q) for q in positions])
    travel_m = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xyz, axis=0), axis=1))])
    bounds = [0, *corners, len(positions) - 1]
    pieces: list[np.ndarray] = []
    sharp: list[int] = []
    rounded = 0
    kept_from = 0  # the next sample not yet copied
    for k, corner in enumerate(corners):
        # As far on both sides (a symmetric curve), as the shorter piece allows
        reach_m = min(blend_m, PIECE_SHARE * (travel_m[corner] - travel_m[bounds[k]]),
                      PIECE_SHARE * (travel_m[bounds[k + 2]] - travel_m[corner]))
        curve = None
        if reach_m > 1e-4:
            leave_m, join_m = travel_m[corner] - reach_m, travel_m[corner] + reach_m
            leave = _at_travel(positions, travel_m, leave_m)
            join = _at_travel(positions, travel_m, join_m)
            curve = _bezier(leave, positions[corner], join)
            strays_m = max(float(np.linalg.norm(tool_xyz(q) - xyz[corner])) for q in curve)
            if strays_m > blend_m + STRAY_SLACK_M:
                curve = None
        if curve is None:
            pieces.append(positions[kept_from:corner])
            sharp.append(sum(len(p) for p in pieces))
            kept_from = corner
            continue
        # The samples before the curve start (strictly before leave_m), the curve, and on
        # from the first sample past join_m.
        pieces.append(positions[kept_from:int(np.searchsorted(travel_m, leave_m, "left"))])
        pieces.append(curve)
        kept_from = int(np.searchsorted(travel_m, join_m, "right"))
        rounded += 1
    pieces.append(positions[kept_from:])
    return RoundedPath(np.vstack([p for p in pieces if len(p)]), tuple(sharp), rounded)


def _at_travel(positions: np.ndarray, travel_m: np.ndarray, at_m: float) -> np.ndarray:
    """The configuration ``at_m`` of tool travel along the path (linear between samples)."""
    k = int(np.clip(np.searchsorted(travel_m, at_m, "right") - 1, 0, len(positions) - 2))
    span = travel_m[k + 1] - travel_m[k]
    fraction = 0.0 if span <= 0.0 else float(np.clip((at_m - travel_m[k]) / span, 0.0, 1.0))
    return positions[k] + fraction * (positions[k + 1] - positions[k])


def _bezier(start: np.ndarray, control: np.ndarray, end: np.ndarray) -> np.ndarray:
    longest = max(float(np.max(np.abs(control - start))), float(np.max(np.abs(end - control))))
    count = max(8, int(np.ceil(2.0 * longest / BEZIER_STEP_RAD)) + 1)
    u = np.linspace(0.0, 1.0, count)[:, None]
    return (1 - u) ** 2 * start + 2 * u * (1 - u) * control + u ** 2 * end
