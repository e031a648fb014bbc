"""A joint trajectory as received, before any check: the driver-side view of JointTrajectory.

Arrays keep the sizes they arrived with (an empty array is an absent field), so validation can
say exactly what was wrong with them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TrajectoryPointCommand:
    time_from_start_s: float
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray


@dataclass(frozen=True)
class TrajectoryCommand:
    """``stamp_s`` 0 means start now."""

    stamp_s: float
    joint_names: tuple[str, ...]
    points: tuple[TrajectoryPointCommand, ...]
