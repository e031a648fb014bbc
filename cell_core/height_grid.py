"""A bin's contents as a coarse height grid, and its text form on perception/status.

Perception measures it (``perception_node.height_map``); the task node reads it to place objects
where the pile is lowest, just above it. Cells are squares in the bin's axes, row 0 at the -x
(length) wall, column 0 at the -y wall; NaN marks a cell the camera did not see.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cell_core.errors import CellError


class HeightGridError(CellError):
    pass


@dataclass(frozen=True)
class HeightGrid:
    center_xy_m: tuple[float, float]  # bin floor centre, world [m]
    yaw_rad: float  # of the bin's length axis
    cell_m: float
    top_z_m: np.ndarray  # (rows, cols) world z of the highest point seen [m]; NaN: unseen

    def encode(self) -> str:
        """``ROWSxCOLS@CELL_MM:X_MM,Y_MM,YAW_MRAD:Z_MM,...`` (row major; -1: unseen)."""
        rows, cols = self.top_z_m.shape
        values = ",".join("-1" if not np.isfinite(z) else str(int(round(1000 * z)))
                          for z in self.top_z_m.ravel())
        x, y = self.center_xy_m
        return (f"{rows}x{cols}@{round(1000 * self.cell_m)}:{round(1000 * x)},"
                f"{round(1000 * y)},{round(1000 * self.yaw_rad)}:{values}")

    @classmethod
    def decode(cls, text: str) -> HeightGrid:
        try:
            shape, pose, values = text.split(":")
            size, cell_mm = shape.split("@")
            rows, cols = (int(v) for v in size.split("x"))
            x_mm, y_mm, yaw_mrad = (int(v) for v in pose.split(","))
            top = np.array([np.nan if v == "-1" else int(v) / 1000 for v in values.split(",")])
            return cls((x_mm / 1000, y_mm / 1000), yaw_mrad / 1000, int(cell_mm) / 1000,
                       top.reshape(rows, cols))
        except ValueError as error:
            raise HeightGridError(f"not a height grid ({error}): {text[:80]!r}") from error

    def highest_under(self, xy_world, radius_m: float, unseen_z_m: float) -> float:
        """Highest top within ``radius_m`` of ``xy_world`` (cells whose centre is within the
        radius plus half a diagonal); an unseen cell there counts as ``unseen_z_m``."""
        c, s = np.cos(self.yaw_rad), np.sin(self.yaw_rad)
        offset = np.asarray(xy_world, dtype=float) - np.asarray(self.center_xy_m)
        local = np.array([c * offset[0] + s * offset[1], -s * offset[0] + c * offset[1]])
        rows, cols = self.top_z_m.shape
        centres_x = (np.arange(rows) + 0.5) * self.cell_m - rows * self.cell_m / 2
        centres_y = (np.arange(cols) + 0.5) * self.cell_m - cols * self.cell_m / 2
        gx, gy = np.meshgrid(centres_x, centres_y, indexing="ij")
        near = np.hypot(gx - local[0], gy - local[1]) <= radius_m + self.cell_m * 0.7071
        if not near.any():
            return unseen_z_m
        values = np.where(np.isfinite(self.top_z_m), self.top_z_m, unseen_z_m)[near]
        return float(np.max(values))
