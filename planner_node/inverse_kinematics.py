"""Inverse kinematics for a tool pose: damped least squares with joint limits.

Seeded from the current or previous configuration, so a sequence of nearby poses (a Cartesian
line) gives a continuous joint path; ``solve_with_restarts`` adds random seeds for a goal far
from any seed. Failures raise ``IkFailure`` that says why (residual after the iterations, or a
solution only outside the joint limits or in collision).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cell_core.errors import CellError
from cell_core.kinematics import ArmKinematics
from cell_core.poses import rotvec_from_rotation


class IkFailure(CellError):
    def __init__(self, reason: str, position_error_m: float = float("nan"),
                 orientation_error_rad: float = float("nan")):
        self.reason = reason
        self.position_error_m = position_error_m
        self.orientation_error_rad = orientation_error_rad
        super().__init__(reason)


@dataclass(frozen=True)
class IkSettings:
    position_tolerance_m: float = 1e-4
    orientation_tolerance_rad: float = 1e-3
    max_iterations: int = 200
    damping: float = 0.02
    max_step_rad: float = 0.2  # per iteration, so the solution stays near the seed's branch


def pose_error(target_world: np.ndarray, current_world: np.ndarray) -> np.ndarray:
    """(6,) twist-like error: position [m] then rotation vector [rad], world axes."""
    position = target_world[:3, 3] - current_world[:3, 3]
    rotation = rotvec_from_rotation(target_world[:3, :3] @ current_world[:3, :3].T)
    return np.concatenate([position, rotation])


def solve(kinematics: ArmKinematics, tool_pose_world: np.ndarray, seed_rad: np.ndarray,
          lower_rad: np.ndarray, upper_rad: np.ndarray,
          settings: IkSettings = IkSettings()) -> np.ndarray:
    """Joint positions [rad] within limits that put the tool at ``tool_pose_world``."""
    target = np.asarray(tool_pose_world, dtype=float)
    if target.shape != (4, 4) or not np.all(np.isfinite(target)):
        raise IkFailure(f"the target pose is not a finite 4x4 matrix: {target.tolist()}")
    q = np.clip(np.asarray(seed_rad, dtype=float), lower_rad, upper_rad)
    damping_sq = settings.damping**2
    error = np.full(6, np.inf)
    for _ in range(settings.max_iterations):
        jacobian, tool = kinematics.jacobian_world(q)
        error = pose_error(target, tool)
        if (np.linalg.norm(error[:3]) < settings.position_tolerance_m
                and np.linalg.norm(error[3:]) < settings.orientation_tolerance_rad):
            return q
        step = _limited_step(jacobian, error, q, lower_rad, upper_rad, damping_sq)
        largest = np.max(np.abs(step))
        if largest > settings.max_step_rad:
            step *= settings.max_step_rad / largest
        q = np.clip(q + step, lower_rad, upper_rad)
    raise IkFailure(
        f"IK did not converge in {settings.max_iterations} iterations: "
        f"{1000 * np.linalg.norm(error[:3]):.1f} mm and "
        f"{np.degrees(np.linalg.norm(error[3:])):.2f} deg from the pose (out of reach, or only "
        "reachable beyond a joint limit)",
        float(np.linalg.norm(error[:3])), float(np.linalg.norm(error[3:])))


def _limited_step(jacobian: np.ndarray, error: np.ndarray, q: np.ndarray,
                  lower_rad: np.ndarray, upper_rad: np.ndarray, damping_sq: float) -> np.ndarray:
    """The damped least-squares step ``dq = J^T (J J^T + lambda^2 I)^-1 e`` (Nakamura &
    Hanafusa / Wampler damping), with the joints that stand at a limit and would be driven
    past it held there: their columns of J are dropped and the step solved again by the
    others (the clamping loop of joint-limit-aware DLS). Clipping the full step instead left
    the solver pushing the blocked joint into its limit for ever, with the redundant arm's
    other joints never asked to make up for it: 1 mm and 0.09 deg short after 100 iterations
    where a pose with the joint at its limit exists (descends refused as out of reach)."""
    free = np.ones(len(q), dtype=bool)
    regularizer = damping_sq * np.eye(jacobian.shape[0])
    while True:
        used = jacobian * free
        step = used.T @ np.linalg.solve(used @ used.T + regularizer, error)
        blocked = free & (((q <= lower_rad) & (step < 0.0)) | ((q >= upper_rad) & (step > 0.0)))
        if not blocked.any():
            return step
        free &= ~blocked


def solve_with_restarts(kinematics: ArmKinematics, tool_pose_world: np.ndarray,
                        seed_rad: np.ndarray, lower_rad: np.ndarray, upper_rad: np.ndarray,
                        is_valid=None, restarts: int = 20, rng_seed: int = 0,
                        settings: IkSettings = IkSettings()) -> np.ndarray:
    """Try the seed first, then seeds drawn around it and over the whole range; return the
    valid solution closest to the seed (``is_valid(q)`` is the collision check)."""
    rng = np.random.default_rng(rng_seed)
    seed = np.asarray(seed_rad, dtype=float)
    seeds = [seed]
    for attempt in range(restarts):
        spread = 0.3 if attempt < restarts // 2 else 1.0
        sample = seed + spread * rng.uniform(lower_rad - seed, upper_rad - seed)
        seeds.append(np.clip(sample, lower_rad, upper_rad))
    best, last_failure, collided = None, None, 0
    for candidate_seed in seeds:
        try:
            q = solve(kinematics, tool_pose_world, candidate_seed, lower_rad, upper_rad, settings)
        except IkFailure as failure:
            last_failure = failure
            continue
        if is_valid is not None and not is_valid(q):
            collided += 1
            continue
        if best is None or np.linalg.norm(q - seed) < np.linalg.norm(best - seed):
            best = q
        if candidate_seed is seed:
            return best  # the seed's own branch: keep the arm's posture
    if best is not None:
        return best
    if collided:
        raise IkFailure(f"every IK solution found ({collided}) is in collision")
    raise last_failure
