"""How high a bin's contents stand, from the depth image: the highest valid point per cell of a
``HeightGrid`` (cell_core.height_grid) over the bin's inner area, as perception measured it."""

from __future__ import annotations

import numpy as np

from cell_core.description import BinDescription, BinPose
from cell_core.height_grid import HeightGrid
from cell_core.poses import invert, transform_points

# Points this close to an inner wall are the wall: its inner face, seen obliquely, stands up to
# the rim there, and the edge cells read as full to the rim with nothing in them.
WALL_FACE_MARGIN_M = 0.015
# A cell reads the highest point in it, so an object's edge raises the whole cell: the placement
# sees every neighbour up to a cell wider than it is. At 4 cm a floor spot beside a tall box read
# as carried by it, and objects went onto the pile above the rim instead (45 % of placements in
# the c03cbea bench). At 2 cm a cell still holds some 40 pixels of the target camera's image.
CELL_M = 0.02


def height_grid(points_world: np.ndarray, bin_pose: BinPose, description: BinDescription,
                cell_m: float = CELL_M) -> HeightGrid:
    """Cells that show only floor read the floor's top; cells with no valid depth are NaN."""
    length, width, height = bin_pose.inner_size_m
    rows, cols = int(np.ceil(length / cell_m)), int(np.ceil(width / cell_m))
    floor_z = description.floor_thickness_m
    flat = points_world.reshape(-1, 3)
    flat = flat[np.all(np.isfinite(flat), axis=1)]
    local = transform_points(invert(bin_pose.matrix), flat)
    # The grid spans rows x cols cells centred on the bin (a little wider than it).
    row = np.floor(local[:, 0] / cell_m + rows / 2).astype(int)
    col = np.floor(local[:, 1] / cell_m + cols / 2).astype(int)
    inside = ((np.abs(local[:, 0]) < length / 2 - WALL_FACE_MARGIN_M)
              & (np.abs(local[:, 1]) < width / 2 - WALL_FACE_MARGIN_M)
              & (local[:, 2] > floor_z - 0.01) & (local[:, 2] < floor_z + height + 0.3))
    top = np.full((rows, cols), -np.inf)
    np.maximum.at(top, (row[inside], col[inside]), local[inside, 2])
    top = np.where(np.isfinite(top), np.maximum(top, floor_z), np.nan)
    return HeightGrid(tuple(bin_pose.center_xy_m), bin_pose.yaw_rad, cell_m, top)
