"""Where each object is, from the simulator's state. For evaluation only: perception and the
task node never read it."""

from __future__ import annotations

import numpy as np

from cell_core.description import BinPose
from cell_core.poses import invert

HELD = "held"
LOST = "lost"


def bin_location(bin_name: str) -> str:
    return f"in_{bin_name}_bin"


def classify_object(position_world_m: np.ndarray, bins: dict, held: bool,
                    rim_margin_m: float = 0.3) -> str:
    """``in_<bin>_bin`` when the centre of mass is over a bin's inner floor and below its rim
    plus ``rim_margin_m`` (a pile may stand above the rim), ``held``, or ``lost``."""
    if held:
        return HELD
    point = np.append(np.asarray(position_world_m, dtype=float), 1.0)
    for name, pose in bins.items():
        pose: BinPose
        local = invert(pose.matrix) @ point
        length, width, height = pose.inner_size_m
        if (abs(local[0]) <= length / 2 and abs(local[1]) <= width / 2
                and -0.01 <= local[2] <= height + rim_margin_m):
            return bin_location(name)
    return LOST


def location_counts(locations: list[str], bins: dict) -> dict:
    counts = {bin_location(name): 0 for name in bins}
    counts.update({HELD: 0, LOST: 0})
    for location in locations:
        counts[location] += 1
    return counts
