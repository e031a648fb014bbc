"""Camera faults injected for tests and demos (off by default): frames dropped, frames
published late, and holes in depth (patches with no return: 0 in the 16UC1 image, the NaN of a
32FC1 one). A late frame keeps the stamp of its exposure, as a slow USB camera's would, so a
consumer that checks stamps sees how old it is. No rclpy here."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraFaultSettings:
    drop_rate: float = 0.0  # share of frames never published [1]
    delay_s: float = 0.0  # frames published this long (sim time) after their stamp [s]
    depth_hole_rate: float = 0.0  # share of frames given one hole in depth [1]
    depth_hole_size_px: int = 40  # side of the square hole [px]

    @property
    def active(self) -> bool:
        return self.drop_rate > 0 or self.delay_s > 0 or self.depth_hole_rate > 0


class CameraFaults:
    """Frames in, the frames due for publishing out (``due``), faults applied on the way."""

    def __init__(self, settings: CameraFaultSettings, rng: np.random.Generator):
        self.settings = settings
        self._rng = rng
        self._waiting: list = []  # frames held back by the delay, oldest first
        self.dropped = 0
        self.holed = 0

    def push(self, frame) -> None:
        settings = self.settings
        if settings.drop_rate > 0 and self._rng.random() < settings.drop_rate:
            self.dropped += 1
            return
        if settings.depth_hole_rate > 0 and self._rng.random() < settings.depth_hole_rate:
            depth = frame.depth_mm.copy()
            height, width = depth.shape
            side = min(settings.depth_hole_size_px, height, width)
            row = int(self._rng.integers(0, height - side + 1))
            column = int(self._rng.integers(0, width - side + 1))
            depth[row:row + side, column:column + side] = 0
            frame = dataclasses.replace(frame, depth_mm=depth)
            self.holed += 1
        self._waiting.append(frame)

    def due(self, now_s: float) -> list:
        """Frames whose delay has passed, in stamp order."""
        ready = [f for f in self._waiting if f.stamp_s + self.settings.delay_s <= now_s]
        self._waiting = [f for f in self._waiting if f.stamp_s + self.settings.delay_s > now_s]
        return ready
