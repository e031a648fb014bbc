"""Time-optimal parameterization of a joint path with toppra, checked the way the driver checks.

The geometric path is a cubic spline through the (densified) waypoints, parameterized by joint
space arc length; toppra (reachability analysis, Pham & Pham 2018) finds the fastest timing
under the joint velocity and acceleration limits, at rest at both ends. The result is sampled at
a fixed period with positions, velocities and accelerations (the last point at zero velocity,
its acceleration the final deceleration), which the driver interpolates with quintic Hermite
splines; that spline is then checked against the real limits, and if it overshoots anywhere the
timing is redone with a larger margin. So every trajectory that leaves
the planner is accepted by a driver that enforces the limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import toppra
import toppra.algorithm
import toppra.constraint

from cell_core.errors import CellError
from cell_core.hermite import hermite_spline

toppra.setup_logging("WARNING")

CHECK_SAMPLES_PER_SEGMENT = 24  # as the sim bridge's controller checks
# toppra's own discretization and the driver's spline between samples may exceed what toppra
# was given (in acceleration by 4-28 % on the short lines into a bin, where the path
# acceleration switches sign between two samples). The first timing uses this fraction of the
# limits; each retry scales the fraction of every limit the sampled spline exceeded by
# TARGET_RATIO / the ratio it reached (at least by MIN_SHRINK), until the spline keeps within
# the limits or MIN_SCALE is passed. (A fixed schedule, 0.99, 0.95, 0.85, 0.7 and 0.5 of the
# acceleration limits, stepped past what was needed: most Cartesian lines ended at 0.7 or 0.5.)
FIRST_SCALE = 0.99
TARGET_RATIO = 0.995
MIN_SHRINK = 0.98
MIN_SCALE = 0.5
MAX_TIMINGS = 10
# A path shorter than this [rad] is timed as one straight rest-to-rest quintic move: toppra
# finds no timing for paths of a few mrad (a re-plan from where the arm already stood 0.004 rad
# from its goal failed three times, and the soak's run with it), and so short a move has no
# shape worth keeping.
SHORT_PATH_RAD = 0.01
QUINTIC_PEAK_VELOCITY = 1.875  # of 10 t^3 - 15 t^4 + 6 t^5: peak of its first derivative
QUINTIC_PEAK_ACCELERATION = 5.7735  # ... and of its second (10 / sqrt(3))


class TimingFailed(CellError):
    pass


@dataclass(frozen=True)
class TimedTrajectory:
    times_s: np.ndarray  # (N,)
    positions_rad: np.ndarray  # (N, dof)
    velocities_rad_s: np.ndarray
    accelerations_rad_s2: np.ndarray | None  # None: positions and velocities only (cubic)
    ideal_duration_s: float  # time-optimal at 100 % of the limits, same path
    velocity_scale: float  # fraction of the limits this timing used
    acceleration_scale: float

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])

    def spline(self):
        return hermite_spline(self.times_s, self.positions_rad, self.velocities_rad_s,
                              self.accelerations_rad_s2)

    def dense_positions(self, max_step_rad: float) -> np.ndarray:
        """Positions along the executed spline with no joint moving more than ``max_step_rad``
        between consecutive samples (for collision checks at a resolution)."""
        spline = self.spline()
        step = np.max(np.abs(np.diff(self.positions_rad, axis=0)), axis=1)
        times = [self.times_s[:1]]
        for k, largest in enumerate(step):
            count = max(1, int(np.ceil(2 * largest / max_step_rad)))
            times.append(np.linspace(self.times_s[k], self.times_s[k + 1], count + 1)[1:])
        return spline(np.concatenate(times))


def densify(waypoints_rad: np.ndarray, max_step_rad: float) -> np.ndarray:
    """Insert points along each straight segment so none is longer than ``max_step_rad``."""
    points = [waypoints_rad[0]]
    for a, b in zip(waypoints_rad[:-1], waypoints_rad[1:], strict=True):
        count = max(1, int(np.ceil(np.max(np.abs(b - a)) / max_step_rad)))
        points.extend(a + (b - a) * (k / count) for k in range(1, count + 1))
    return np.array(points)


def _dedupe(waypoints_rad: np.ndarray, tolerance_rad: float = 1e-5) -> np.ndarray:
    """Waypoints without repeats: a step under ``tolerance_rad`` (far below any tolerance of
    the driver) is no motion, and toppra finds no timing for a path that short."""
    keep = [0] + [k for k in range(1, len(waypoints_rad))
                  if np.max(np.abs(waypoints_rad[k] - waypoints_rad[k - 1])) > tolerance_rad]
    return waypoints_rad[keep]


def _toppra(waypoints_rad, velocity_rad_s, acceleration_rad_s2):
    lengths = np.linalg.norm(np.diff(waypoints_rad, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(lengths)])
    path = toppra.SplineInterpolator(s / s[-1], waypoints_rad, bc_type="natural")
    velocity = toppra.constraint.JointVelocityConstraint(
        np.vstack([-velocity_rad_s, velocity_rad_s]).T)
    acceleration = toppra.constraint.JointAccelerationConstraint(
        np.vstack([-acceleration_rad_s2, acceleration_rad_s2]).T,
        discretization_scheme=toppra.constraint.DiscretizationType.Interpolation)
    gridpoints = np.linspace(0.0, 1.0, int(np.clip(40 * s[-1], 100, 1500)))
    instance = toppra.algorithm.TOPPRA([velocity, acceleration], path, gridpoints=gridpoints,
                                       parametrizer="ParametrizeConstAccel")
    trajectory = instance.compute_trajectory(0.0, 0.0)
    if trajectory is None:
        raise TimingFailed(f"toppra found no feasible timing for a {s[-1]:.3f} rad path")
    return trajectory


def _limit_ratio(times, positions, velocities, accelerations, velocity_rad_s,
                 acceleration_rad_s2) -> tuple[float, float]:
    spline = hermite_spline(times, positions, velocities, accelerations)
    fractions = np.linspace(0.0, 1.0, CHECK_SAMPLES_PER_SEGMENT + 1)
    samples = (times[:-1, None] + np.diff(times)[:, None] * fractions[None, :]).ravel()
    velocity = np.max(np.abs(spline.derivative(1)(samples)) / velocity_rad_s)
    acceleration = np.max(np.abs(spline.derivative(2)(samples)) / acceleration_rad_s2)
    return float(velocity), float(acceleration)


def time_optimal(waypoints_rad: np.ndarray, velocity_limits_rad_s, acceleration_limits_rad_s2,
                 sample_period_s: float = 0.02,
                 with_accelerations: bool = True) -> TimedTrajectory:
    """Fastest timing of the path through ``waypoints_rad`` (N, dof) that the driver's spline
    keeps within the limits, starting and ending at rest. Without accelerations the points
    carry positions and velocities only, and the driver's spline is cubic (C1: it may change
    acceleration at a point, as a trajectory that stops and goes on must)."""
    waypoints = _dedupe(np.asarray(waypoints_rad, dtype=float))
    velocity_limits = np.asarray(velocity_limits_rad_s, dtype=float)
    acceleration_limits = np.asarray(acceleration_limits_rad_s2, dtype=float)
    dof = waypoints.shape[1]
    if len(waypoints) < 2:  # already there: a single resting point, held for one period
        positions = np.vstack([waypoints[0], waypoints[0]])
        zeros = np.zeros((2, dof))
        return TimedTrajectory(np.array([0.0, sample_period_s]), positions, zeros, zeros, 0.0,
                               1.0, 1.0)
    if float(np.sum(np.linalg.norm(np.diff(waypoints, axis=0), axis=1))) < SHORT_PATH_RAD:
        return _short_move(waypoints[0], waypoints[-1], velocity_limits, acceleration_limits,
                           sample_period_s, with_accelerations)
    ideal_s = _toppra(waypoints, velocity_limits, acceleration_limits).duration
    velocity_scale = acceleration_scale = FIRST_SCALE
    for _ in range(MAX_TIMINGS):
        trajectory = _toppra(waypoints, velocity_limits * velocity_scale,
                             acceleration_limits * acceleration_scale)
        count = max(2, int(np.ceil(trajectory.duration / sample_period_s)) + 1)
        times = np.linspace(0.0, trajectory.duration, count)
        positions = trajectory(times)
        velocities = trajectory(times, 1)
        accelerations = trajectory(times, 2) if with_accelerations else None
        positions[0], positions[-1] = waypoints[0], waypoints[-1]
        velocities[0] = velocities[-1] = 0.0  # at rest at both ends
        ratios = _limit_ratio(times, positions, velocities, accelerations, velocity_limits,
                              acceleration_limits)
        if ratios[0] <= 1.0 and ratios[1] <= 1.0:
            return TimedTrajectory(times, positions, velocities, accelerations, float(ideal_s),
                                   velocity_scale, acceleration_scale)
        tried = (velocity_scale, acceleration_scale)
        velocity_scale, acceleration_scale = (
            scale * min(MIN_SHRINK, TARGET_RATIO / ratio) if ratio > 1.0 else scale
            for scale, ratio in zip(tried, ratios, strict=True))
        if min(velocity_scale, acceleration_scale) < MIN_SCALE:
            break
    raise TimingFailed(
        f"no timing within the limits: the sampled spline still reaches {100 * ratios[0]:.1f} % "
        f"of the velocity and {100 * ratios[1]:.1f} % of the acceleration limit at "
        f"{tried[0]:.0%}/{tried[1]:.0%} of them")


def _short_move(start_rad, goal_rad, velocity_limits, acceleration_limits,
                sample_period_s: float, with_accelerations: bool) -> TimedTrajectory:
    """``start_rad`` to ``goal_rad`` on the joint-space line, as the quintic 10 t^3 - 15 t^4 +
    6 t^5 (at rest at both ends, acceleration 0 there), in the least time that keeps its peak
    velocity and acceleration within 95 % of every joint's limits; at least two periods."""
    delta = goal_rad - start_rad

    def least_time_s(scale: float) -> float:  # at ``scale`` of every limit
        return float(max(
            np.max(QUINTIC_PEAK_VELOCITY * np.abs(delta) / (scale * velocity_limits)),
            np.max(np.sqrt(QUINTIC_PEAK_ACCELERATION * np.abs(delta)
                           / (scale * acceleration_limits)))))
    needed_s, ideal_s = least_time_s(0.95), least_time_s(1.0)
    count = max(3, int(np.ceil(needed_s / sample_period_s)) + 1)
    duration_s = (count - 1) * sample_period_s
    tau = np.linspace(0.0, 1.0, count)[:, None]
    shape = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    rate = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration_s
    curvature = (60 * tau - 180 * tau**2 + 120 * tau**3) / duration_s**2
    positions = start_rad + shape * delta
    positions[-1] = goal_rad
    return TimedTrajectory(np.linspace(0.0, duration_s, count), positions, rate * delta,
                           curvature * delta if with_accelerations else None, ideal_s,
                           0.95, 0.95)
