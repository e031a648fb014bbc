"""Joint trajectory commands: validation and spline interpolation. Pure numpy/scipy.

Semantics follow ros2_control's joint_trajectory_controller topic interface, stricter, because a
real driver must not execute anything unsafe:

- Points are interpolated with Hermite splines: cubic from positions and velocities, quintic when
  every point also has accelerations (scipy ``BPoly.from_derivatives``). Velocities are required:
  a positions-only trajectory implies velocity steps (infinite acceleration) at every point.
- A first point at ``time_from_start == 0`` must match the current state within
  ``start_tolerance_rad``; a first point later than 0 is reached by a spline from the current
  state, checked like every other segment.
- The whole spline, not just the points, is checked against the joint position, velocity and
  acceleration limits. Nothing is scaled: what is commanded runs as commanded or not at all.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BPoly

from cell_core.errors import CellError
from cell_core.hermite import hermite_spline
from cell_core.trajectory_command import TrajectoryCommand

SAMPLES_PER_SEGMENT = 24
LIMIT_TOLERANCE = 1e-6  # relative; float noise, not a margin


class RejectionReason(enum.Enum):
    ESTOP_ACTIVE = "estop_active"
    EMPTY = "no_points"
    UNKNOWN_JOINT = "unknown_joint"
    MISSING_JOINT = "missing_joint"
    DUPLICATE_JOINT = "duplicate_joint"
    SIZE_MISMATCH = "size_mismatch"
    MISSING_VELOCITIES = "missing_velocities"
    NOT_FINITE = "not_finite"
    TIME_NOT_INCREASING = "time_not_increasing"
    POSITION_LIMIT = "position_limit"
    VELOCITY_LIMIT = "velocity_limit"
    ACCELERATION_LIMIT = "acceleration_limit"
    START_MISMATCH = "start_state_mismatch"
    NONZERO_FINAL_VELOCITY = "nonzero_final_velocity"
    ENDS_IN_PAST = "ends_in_past"


class TrajectoryRejected(CellError):
    def __init__(self, reason: RejectionReason, detail: str):
        self.reason = reason
        self.detail = detail
        super().__init__(f"trajectory rejected ({reason.value}): {detail}")


@dataclass(frozen=True)
class JointLimits:
    """Per joint, in the controller's joint order [rad, rad/s, rad/s^2]."""

    joint_names: tuple[str, ...]
    lower_rad: np.ndarray
    upper_rad: np.ndarray
    velocity_rad_s: np.ndarray
    acceleration_rad_s2: np.ndarray


@dataclass(frozen=True)
class JointSpline:
    """A validated trajectory: a spline over [0, duration] starting at ``start_time_s``."""

    start_time_s: float
    knot_times_s: np.ndarray
    spline: BPoly

    @property
    def duration_s(self) -> float:
        return float(self.knot_times_s[-1])

    @property
    def end_time_s(self) -> float:
        return self.start_time_s + self.duration_s

    def sample(self, time_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Setpoint (positions, velocities) at absolute time; held at the ends."""
        local = min(max(time_s - self.start_time_s, 0.0), self.duration_s)
        return self.spline(local), self.spline.derivative(1)(local)

    @property
    def final_positions(self) -> np.ndarray:
        return self.spline(self.duration_s)


def _reorder(command: TrajectoryCommand, limits: JointLimits) -> np.ndarray:
    """Index map from the command's joint order to the controller's; rejects bad names."""
    names = command.joint_names
    seen = set()
    for name in names:
        if name in seen:
            raise TrajectoryRejected(RejectionReason.DUPLICATE_JOINT,
                                     f"joint '{name}' appears more than once in joint_names")
        seen.add(name)
        if name not in limits.joint_names:
            raise TrajectoryRejected(
                RejectionReason.UNKNOWN_JOINT,
                f"joint '{name}' is not one of {', '.join(limits.joint_names)}")
    missing = [n for n in limits.joint_names if n not in seen]
    if missing:
        raise TrajectoryRejected(RejectionReason.MISSING_JOINT,
                                 f"joint_names lacks {', '.join(missing)}")
    return np.array([names.index(n) for n in limits.joint_names])


def _point_arrays(command: TrajectoryCommand, order: np.ndarray):
    count = len(command.joint_names)
    times, positions, velocities, accelerations = [], [], [], []
    with_accelerations = all(len(p.accelerations) > 0 for p in command.points)
    for index, point in enumerate(command.points):
        if len(point.positions) != count:
            raise TrajectoryRejected(
                RejectionReason.SIZE_MISMATCH,
                f"point {index} has {len(point.positions)} positions for {count} joints")
        if len(point.velocities) == 0:
            raise TrajectoryRejected(
                RejectionReason.MISSING_VELOCITIES,
                f"point {index} has no velocities (positions-only trajectories imply velocity "
                "steps; send velocities, and accelerations for quintic interpolation)")
        if len(point.velocities) != count:
            raise TrajectoryRejected(
                RejectionReason.SIZE_MISMATCH,
                f"point {index} has {len(point.velocities)} velocities for {count} joints")
        if len(point.accelerations) not in (0, count):
            raise TrajectoryRejected(
                RejectionReason.SIZE_MISMATCH,
                f"point {index} has {len(point.accelerations)} accelerations for {count} joints")
        values = [point.time_from_start_s, *point.positions, *point.velocities,
                  *point.accelerations]
        if not all(math.isfinite(v) for v in values):
            raise TrajectoryRejected(RejectionReason.NOT_FINITE,
                                     f"point {index} contains NaN or Inf")
        times.append(point.time_from_start_s)
        positions.append(np.asarray(point.positions, dtype=float)[order])
        velocities.append(np.asarray(point.velocities, dtype=float)[order])
        if with_accelerations:
            accelerations.append(np.asarray(point.accelerations, dtype=float)[order])
    acc = np.array(accelerations) if with_accelerations else None
    return np.array(times), np.array(positions), np.array(velocities), acc


def _check_spline(spline: BPoly, knots: np.ndarray, limits: JointLimits) -> None:
    fractions = np.linspace(0.0, 1.0, SAMPLES_PER_SEGMENT + 1)
    samples = (knots[:-1, None] + np.diff(knots)[:, None] * fractions[None, :]).ravel()
    checks = (
        (spline(samples), None, RejectionReason.POSITION_LIMIT, "rad"),
        (spline.derivative(1)(samples), limits.velocity_rad_s, RejectionReason.VELOCITY_LIMIT,
         "rad/s"),
        (spline.derivative(2)(samples), limits.acceleration_rad_s2,
         RejectionReason.ACCELERATION_LIMIT, "rad/s^2"),
    )
    for values, bound, reason, unit in checks:
        if bound is None:
            below = values < limits.lower_rad - 1e-9
            above = values > limits.upper_rad + 1e-9
            bad = below | above
            if bad.any():
                k, j = np.argwhere(bad)[0]
                raise TrajectoryRejected(
                    reason, f"joint {limits.joint_names[j]} reaches {values[k, j]:.4f} {unit} at "
                    f"t={samples[k]:.3f} s, outside [{limits.lower_rad[j]:.4f}, "
                    f"{limits.upper_rad[j]:.4f}]")
            continue
        ratio = np.abs(values) / bound
        k, j = np.unravel_index(np.argmax(ratio), ratio.shape)
        if ratio[k, j] > 1.0 + LIMIT_TOLERANCE:
            raise TrajectoryRejected(
                reason, f"joint {limits.joint_names[j]} reaches {abs(values[k, j]):.4f} {unit} at "
                f"t={samples[k]:.3f} s ({100 * ratio[k, j]:.1f} % of its {bound[j]:.4f} {unit} "
                "limit, including what the spline implies between points)")


def _check_start(values: np.ndarray, current: np.ndarray, tolerance: float,
                 limits: JointLimits, what: str, unit: str) -> None:
    error = np.abs(values - current)
    j = int(np.argmax(error))
    if error[j] > tolerance:
        raise TrajectoryRejected(
            RejectionReason.START_MISMATCH,
            f"{what} is {error[j]:.4f} {unit} from the current state of "
            f"{limits.joint_names[j]} (tolerance {tolerance} {unit})")


def validate_trajectory(command: TrajectoryCommand, limits: JointLimits,
                        current_positions: np.ndarray, current_velocities: np.ndarray,
                        now_s: float, start_tolerance_rad: float = 0.01,
                        start_velocity_tolerance_rad_s: float = 0.05) -> JointSpline:
    """Check a command against the limits and the current state; return its spline.

    Raises ``TrajectoryRejected`` with the first problem found.
    """
    if not command.points:
        raise TrajectoryRejected(RejectionReason.EMPTY, "the trajectory has no points")
    if not math.isfinite(command.stamp_s):
        raise TrajectoryRejected(RejectionReason.NOT_FINITE, "header.stamp is not finite")
    order = _reorder(command, limits)
    times, positions, velocities, accelerations = _point_arrays(command, order)
    if times[0] < 0.0 or np.any(np.diff(times) <= 0.0):
        bad = 0 if times[0] < 0 else int(np.argmax(np.diff(times) <= 0.0)) + 1
        raise TrajectoryRejected(
            RejectionReason.TIME_NOT_INCREASING,
            f"time_from_start must be >= 0 and strictly increasing; point {bad} has "
            f"{times[bad]:.6f} s after {times[bad - 1] if bad else 0.0:.6f} s")
    # At rest means zero velocity (as ros2_control checks): the last point's acceleration is
    # the approach's deceleration, the mirror of the step a trajectory starts with.
    if np.max(np.abs(velocities[-1])) > 1e-6:
        raise TrajectoryRejected(
            RejectionReason.NONZERO_FINAL_VELOCITY,
            f"the last point must be at rest; velocities {np.round(velocities[-1], 4).tolist()}")
    start_time_s = now_s if command.stamp_s == 0.0 else command.stamp_s
    if start_time_s + times[-1] < now_s:
        raise TrajectoryRejected(
            RejectionReason.ENDS_IN_PAST,
            f"stamped {command.stamp_s:.3f} s + {times[-1]:.3f} s ends before now "
            f"({now_s:.3f} s)")
    if times[0] == 0.0:
        _check_start(positions[0], current_positions, start_tolerance_rad, limits,
                     "first point", "rad")
        _check_start(velocities[0], current_velocities, start_velocity_tolerance_rad_s, limits,
                     "first point velocity", "rad/s")
        # The first point is used as sent: it is within the tolerance of the measured state,
        # and replacing it would bend the first segment (a measured state a few mrad off the
        # planned start, over one 20 ms segment, is an acceleration far past the limit).
    else:
        times = np.concatenate([[0.0], times])
        positions = np.vstack([current_positions, positions])
        velocities = np.vstack([current_velocities, velocities])
        if accelerations is not None:
            accelerations = np.vstack([np.zeros(len(order)), accelerations])
    if len(times) == 1:  # a single point at t=0 equal to the current state: hold it
        times = np.array([0.0, 1e-3])
        positions = np.vstack([positions, positions])
        velocities = np.zeros((2, len(order)))
        accelerations = None
    spline = hermite_spline(times, positions, velocities, accelerations)
    _check_spline(spline, times, limits)
    result = JointSpline(start_time_s=start_time_s, knot_times_s=times, spline=spline)
    if start_time_s < now_s:  # stamped in the past: it would start mid-way, so check there
        _check_start(result.sample(now_s)[0], current_positions, start_tolerance_rad, limits,
                     f"stamped {now_s - start_time_s:.3f} s in the past, its setpoint now",
                     "rad")
    return result


def stop_spline(positions: np.ndarray, velocities: np.ndarray,
                acceleration_rad_s2: np.ndarray, now_s: float) -> JointSpline:
    """A path-keeping controlled stop from the current setpoint at the acceleration limits.

    Every joint decelerates uniformly over the same time, the longest any joint needs at its
    limit, so the arm stays on its current joint-space direction until standstill.
    """
    duration_s = max(float(np.max(np.abs(velocities) / acceleration_rad_s2)), 1e-3)
    final = positions + velocities * duration_s / 2.0
    derivatives = np.stack([
        np.vstack([positions, final]),
        np.vstack([velocities, np.zeros_like(velocities)]),
        np.vstack([-velocities / duration_s, -velocities / duration_s]),
    ], axis=1)
    spline = BPoly.from_derivatives(np.array([0.0, duration_s]), derivatives)
    return JointSpline(start_time_s=now_s, knot_times_s=np.array([0.0, duration_s]),
                       spline=spline)
