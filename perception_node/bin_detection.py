"""Bin pose from depth (the spade projects' method): the rim, its minimum-area rectangle.

The top of the bin walls is a thin rectangular ring at a known height (floor thickness + inner
height, from the cell description). Points in that height band near where the bin is expected
are the rim; OpenCV's ``minAreaRect`` gives a first rectangle, and each wall's centre line is
then fitted robustly (``cv2.fitLine`` with the Huber loss) from the points near it, which
removes the bias of noisy outliers on the hull. The result: the bin's floor-centre pose (yaw of
its length axis) and inner size.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cell_core.description import BinDescription, BinPose
from cell_core.errors import CellError

RIM_BAND_M = 0.012  # points this far below the rim top (and 4 mm above) count as rim
SEARCH_RADIUS_M = 0.40  # around the nominal centre
WALL_BAND_M = 0.02  # points this close to a first-guess wall line are fitted to it
MIN_RIM_POINTS = 200


class BinNotFound(CellError):
    pass


@dataclass(frozen=True)
class BinEstimate:
    name: str
    pose: BinPose
    rim_points: int
    rms_m: float  # RMS distance of the rim points from their wall lines


def detect_bin(points_world: np.ndarray, description: BinDescription) -> BinEstimate:
    nominal = description.nominal
    rim_z = description.floor_thickness_m + nominal.inner_size_m[2]
    flat = points_world.reshape(-1, 3)
    flat = flat[np.all(np.isfinite(flat), axis=1)]
    near = np.linalg.norm(flat[:, :2] - np.array(nominal.center_xy_m), axis=1) < SEARCH_RADIUS_M
    band = (flat[:, 2] > rim_z - RIM_BAND_M) & (flat[:, 2] < rim_z + 0.004)
    rim = flat[near & band, :2].astype(np.float32)
    if len(rim) < MIN_RIM_POINTS:
        raise BinNotFound(f"bin {description.name}: {len(rim)} rim points at z = {rim_z:.3f} m "
                          f"within {SEARCH_RADIUS_M} m of its nominal centre (need "
                          f"{MIN_RIM_POINTS}); is it in the camera's view?")
    (cx, cy), (w, h), angle_deg = cv2.minAreaRect(rim)
    yaw = np.radians(angle_deg)
    if w < h:
        w, h, yaw = h, w, yaw + np.pi / 2
    centre = np.array([cx, cy])
    t = description.wall_thickness_m
    for _ in range(2):  # refine: fit each wall's centre line
        axes = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])
        local = (rim - centre) @ axes.T
        half = np.array([w, h]) / 2 - t / 2
        offsets, directions = [], []
        for axis in (0, 1):
            for sign in (1.0, -1.0):
                near_wall = np.abs(local[:, axis] - sign * half[axis]) < WALL_BAND_M
                other = 1 - axis
                inside = np.abs(local[:, other]) < half[other] - 0.03  # skip the corners
                chosen = local[near_wall & inside]
                if len(chosen) < 20:
                    raise BinNotFound(f"bin {description.name}: too few points on one wall")
                line = cv2.fitLine(chosen.astype(np.float32), cv2.DIST_HUBER, 0, 0.01, 0.01)
                vx, vy, x0, y0 = line.ravel()
                direction = np.array([vx, vy])
                if direction[other] < 0:
                    direction = -direction
                directions.append(np.arctan2(direction[axis], direction[other])
                                  * (-1 if axis == 0 else 1))
                offsets.append(float((x0, y0)[axis]))
        rotation = float(np.mean(directions))
        x_plus, x_minus, y_plus, y_minus = offsets
        shift_local = np.array([(x_plus + x_minus) / 2, (y_plus + y_minus) / 2])
        centre = centre + shift_local @ axes
        w = (x_plus - x_minus) + t
        h = (y_plus - y_minus) + t
        yaw = yaw + rotation
    # Length axis yaw is defined mod pi: take the one closest to the nominal.
    yaw = nominal.yaw_rad + (yaw - nominal.yaw_rad + np.pi / 2) % np.pi - np.pi / 2
    axes = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])
    local = (rim - centre) @ axes.T
    wall = np.minimum(np.abs(np.abs(local[:, 0]) - (w / 2 - t / 2)),
                      np.abs(np.abs(local[:, 1]) - (h / 2 - t / 2)))
    inner = (float(w - 2 * t), float(h - 2 * t), float(nominal.inner_size_m[2]))
    pose = BinPose((float(centre[0]), float(centre[1])), float(yaw), inner)
    return BinEstimate(description.name, pose, len(rim), float(np.sqrt(np.mean(wall**2))))
