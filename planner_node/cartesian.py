"""Straight tool lines (descend, lift, lower, retreat) solved by IK at fine steps.

Position is interpolated linearly and orientation by slerp between consecutive waypoints; each
step is solved by IK seeded from the previous one, so the joint path is continuous. A step whose
IK fails, that jumps in joint space, or that collides ends the path there: the result says how
much of the line was achieved (MoveIt's ``computeCartesianPath`` fraction) and why it stopped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from planner_node.inverse_kinematics import IkFailure, IkSettings, solve
from planner_node.planning_scene import PlanningScene, sliding_on

# Tight tolerances: the timing spline runs through these points, so IK noise becomes curvature.
IK_STEP_SETTINGS = IkSettings(position_tolerance_m=1e-5, orientation_tolerance_rad=1e-4,
                              max_iterations=100, max_step_rad=0.1)


@dataclass(frozen=True)
class CartesianPath:
    positions_rad: np.ndarray  # (N, dof) joint configurations of the achieved part
    fraction: float  # achieved tool path length / requested [0, 1]
    stop_reason: str  # "" when fraction == 1
    waypoint_indices: tuple[int, ...] = ()  # index in positions_rad where each waypoint is


def interpolate_poses(start_world: np.ndarray, end_world: np.ndarray, step_m: float,
                      step_rad: float) -> list[np.ndarray]:
    """Poses from start (excluded) to end (included) no further apart than the steps."""
    distance = float(np.linalg.norm(end_world[:3, 3] - start_world[:3, 3]))
    rotations = Rotation.from_matrix(np.stack([start_world[:3, :3], end_world[:3, :3]]))
    angle = float((rotations[1] * rotations[0].inv()).magnitude())
    count = max(1, int(np.ceil(max(distance / step_m, angle / step_rad))))
    fractions = np.arange(1, count + 1) / count
    slerp = Slerp([0.0, 1.0], rotations)(fractions).as_matrix()
    poses = []
    for fraction, rotation in zip(fractions, slerp, strict=True):
        pose = np.eye(4)
        pose[:3, :3] = rotation
        pose[:3, 3] = start_world[:3, 3] + fraction * (end_world[:3, 3] - start_world[:3, 3])
        poses.append(pose)
    return poses


def straight_line_path(scene: PlanningScene, start_rad: np.ndarray, waypoints_world,
                       step_m: float = 0.005, step_rad: float = 0.02,
                       max_joint_step_rad: float = 0.1,
                       held_contact_m: float = 0.0,
                       padding_m: float | None = None) -> CartesianPath:
    """Joint path along straight tool lines from FK(start) through each waypoint.

    A held object rests on something when it is picked: within ``held_contact_m`` of the start
    its contacts are allowed (MoveIt's touch links for an attached object). Beyond it, it may
    slide along what it touched at the start no deeper than there (``sliding_on``: a box
    leaning on a wall, lifted along it); any other contact is a collision. ``padding_m`` is
    the clearance kept (default: the scene's)."""
    kinematics = scene.kinematics
    q = np.asarray(start_rad, dtype=float)
    pose = kinematics.tool_pose_world(q)
    touches = scene.held_resting_on(q, padding_m) if scene.attached is not None else {}
    positions = [q]
    segment_starts = [pose] + list(waypoints_world[:-1])
    lengths = [float(np.linalg.norm(b[:3, 3] - a[:3, 3]))
               for a, b in zip(segment_starts, waypoints_world, strict=True)]
    total_m = sum(lengths)
    done_m = 0.0
    reached: list[int] = []
    for index, (segment_start, target) in enumerate(
            zip(segment_starts, waypoints_world, strict=True)):
        steps = interpolate_poses(segment_start, target, step_m, step_rad)
        for number, step_pose in enumerate(steps, start=1):
            reason = ""
            try:
                q_next = solve(kinematics, step_pose, q, scene.lower_rad, scene.upper_rad,
                               IK_STEP_SETTINGS)
            except IkFailure as failure:
                reason = f"waypoint {index}: {failure.reason}"
            else:
                jump = float(np.max(np.abs(q_next - q)))
                moved_m = float(np.linalg.norm(step_pose[:3, 3] - pose[:3, 3]))
                collisions = [c for c in scene.collisions(q_next, padding_m)
                              if not c.body_a.startswith("held") or (
                                  moved_m > held_contact_m and not sliding_on(c, touches))]
                if jump > max_joint_step_rad:
                    reason = (f"waypoint {index}: a {np.degrees(jump):.1f} deg joint jump "
                              f"between IK steps (limit {np.degrees(max_joint_step_rad):.1f}"
                              " deg; a singularity or a joint limit on the way)")
                elif collisions:
                    reason = f"waypoint {index}: collision {collisions[0]}"
            if reason:
                achieved = done_m + lengths[index] * (number - 1) / len(steps)
                fraction = achieved / total_m if total_m > 0 else 0.0
                return CartesianPath(np.array(positions), fraction, reason)
            q = q_next
            positions.append(q)
        done_m += lengths[index]
        reached.append(len(positions) - 1)
    return CartesianPath(np.array(positions), 1.0, "", tuple(reached))
