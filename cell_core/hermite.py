"""The driver contract's interpolation between trajectory points (docs/interfaces.md).

Cubic Hermite from positions and velocities, quintic when accelerations are given too (scipy
``BPoly.from_derivatives``). The driver executes this spline and the planner checks its output
against the same spline, so "within limits" means the same thing on both sides.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import BPoly


def hermite_spline(times_s: np.ndarray, positions: np.ndarray, velocities: np.ndarray,
                   accelerations: np.ndarray | None = None) -> BPoly:
    """Spline through (N,) knot times and (N, dof) derivatives; N >= 2."""
    derivatives = [positions, velocities] + ([accelerations] if accelerations is not None else [])
    return BPoly.from_derivatives(np.asarray(times_s, dtype=float),
                                  np.stack(derivatives, axis=1))
