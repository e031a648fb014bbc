"""The motion planner behind planner_node: requests in, checked trajectories or reasons out.

No rclpy here. ``MotionPlanner`` owns one ``PlanningScene`` and answers three kinds of request:

- a joint goal whose start and goal are named configurations with a precomputed motion: looked
  up (the warehouse pipeline's replayed RRT* motions);
- any other joint goal: planned online with RRTConnect within a time budget, simplified and
  time-parameterized;
- straight tool lines through Cartesian waypoints (descend, lift, lower, retreat), at rest at
  each waypoint, or with the corners between them rounded where the requester allows it.

Every trajectory passes one final check before it is returned — joint limits, velocity and
acceleration limits on the spline the driver will execute, and collisions at a fine joint step —
so the planner never returns a trajectory that breaks a limit or collides. Every failure is a
``PlanningFailed`` with a reason a person can act on.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from cell_core.description import BinPose, CellDescription
from cell_core.errors import CellError
from planner_node.blending import round_corners
from planner_node.cartesian import straight_line_path
from planner_node.inverse_kinematics import IkFailure, solve_with_restarts
from planner_node.motion_library import LibrarySettings, MotionLibrary, build_library
from planner_node.ompl_adapter import NoPathFound, plan_joint_path
from planner_node.planning_scene import AttachedBody, PlanningScene, sliding_on
from planner_node.time_parameterization import (
    TimedTrajectory,
    TimingFailed,
    densify,
    time_optimal,
)

ENVELOPE = "envelope"
NOTHING = "none"
# Via's joint move sampled this finely before its corner with the first line is rounded
# (the tool travel along it is measured at these samples) [rad]
LEAD_STEP_RAD = 0.01


class PlanningFailed(CellError):
    def __init__(self, reason: str, planning_time_s: float = 0.0, fraction: float = 0.0):
        self.reason = reason
        self.planning_time_s = planning_time_s
        self.fraction = fraction
        super().__init__(reason)


@dataclass(frozen=True)
class PlannerSettings:
    online_budget_s: float = 1.0
    collision_padding_m: float = 0.01  # clearance kept by planned motions [m]
    check_step_rad: float = 0.008  # final collision check step (~1 cm at the tool) [rad]
    cartesian_step_m: float = 0.005
    cartesian_step_rad: float = 0.02
    cartesian_max_joint_step_rad: float = 0.1
    cartesian_padding_m: float = 0.003
    held_contact_m: float = 0.02  # a held object may touch what it rested on this near the start
    sample_period_s: float = 0.02
    library: LibrarySettings = field(default_factory=lambda: LibrarySettings(
        grid_points_per_bin=5, clearance_m=0.03, rrt_star_budget_s=1.5, simplify_budget_s=0.5,
        resolution_rad=0.01, padding_m=0.01))


@dataclass(frozen=True)
class JointRequest:
    joint_names: tuple[str, ...]
    start_rad: np.ndarray
    goal_rad: np.ndarray
    held: str = NOTHING  # none, envelope, a catalogue object or box:X,Y,Z[,YAW_DEG] (tool axes)
    budget_s: float | None = None
    speed: float = 1.0  # fraction of the joint velocity and acceleration limits (a heavy load)


@dataclass(frozen=True)
class CartesianRequest:
    joint_names: tuple[str, ...]
    start_rad: np.ndarray
    waypoints_world: tuple[np.ndarray, ...]  # tool poses T_world_tool
    held: str = NOTHING
    speed: float = 1.0  # fraction of the joint velocity and acceleration limits (a push)
    # A named configuration: the first waypoint is reached by a joint move (see plan_cartesian)
    via: str = ""
    budget_s: float | None = None  # for that joint move; None: the online default
    # Corners (the waypoints between the first and the last, and the end of via's joint move)
    # taken without stopping, the tool at most this far [m] of travel off each (blending.py)
    blend_m: float = 0.0


@dataclass(frozen=True)
class PlanResult:
    trajectory: TimedTrajectory
    source: str  # "precomputed", "online" or "cartesian"
    planning_time_s: float
    path_length_rad: float
    start_name: str = ""
    goal_name: str = ""
    corners_rounded: int = 0  # Cartesian with blend_m: corners taken without stopping


class MotionPlanner:
    def __init__(self, cell: CellDescription, settings: PlannerSettings = PlannerSettings(),
                 bin_poses: dict[str, BinPose] | None = None, cache_dir: str = "",
                 log=None):
        """``cache_dir``: where the scene keeps the arm's self-collision matrix ("": none);
        ``log(text)``: what the planner decides on its own (a library motion given up)."""
        self.log = log or (lambda _text: None)
        self.cell = cell
        self.arm = cell.arm
        self.settings = settings
        self.scene = PlanningScene(cell, bin_poses, settings.collision_padding_m, cache_dir)
        self.velocity_limits = np.array(self.arm.velocity_limits_rad_s)
        self.acceleration_limits = np.array(self.arm.acceleration_limits_rad_s2)
        self.library: MotionLibrary | None = None
        # After the bins moved under a prepared library: its motions found still clear of
        # them, each checked the first time it is asked for (None: the bins have not moved).
        self._checked_motions: set[tuple[str, str]] | None = None

    def close(self) -> None:
        self.scene.close()

    def place_bins(self, bin_poses: dict[str, BinPose]) -> list[str]:
        """Plan against the measured ``bin_poses`` from now on; the names of the bins that
        moved are returned. Before the library is prepared, its motions and cache key are made
        for the bins as placed. After it (a scene reset, a bin swapped for another), the
        library stays: each of its motions is checked against the bins where they are now the
        first time it is asked for, and one that reaches into them is given up and planned
        online from then on. Its named configurations stay where they were (a few cm off the
        centre of a bin that moved is still over it)."""
        moved = [name for name, pose in bin_poses.items()
                 if self.scene.bin_poses.get(name) != pose]
        self.scene.place_bins(bin_poses)
        if moved and self.library is not None:
            self._checked_motions = set()
        return moved

    def _still_clear(self, motion) -> bool:
        """Whether a library motion is clear of the bins as they are now (always, where they
        have not moved since it was planned): its path, with the envelope it was planned with,
        at the library's resolution and padding."""
        pair = (motion.start, motion.goal)
        if self._checked_motions is None or pair in self._checked_motions:
            return True
        previous = self.scene.attached
        self.scene.attach(AttachedBody.envelope_of(self.cell.objects.values())
                          if motion.carries_objects else None)
        try:
            blocked = self.scene.first_invalid(motion.trajectory.positions_rad,
                                               self.settings.library.resolution_rad)
        finally:
            self.scene.attach(previous)
        if blocked is None:
            self._checked_motions.add(pair)
            return True
        self.library.drop(*pair)
        self.log(f"library motion {motion.start} -> {motion.goal} reaches into the bins as "
                 f"they are now (at its point {blocked}): planned online from now on")
        return False

    # --- library ------------------------------------------------------------------------------
    def prepare_library(self, cache_dir: str, log=print, should_stop=None) -> MotionLibrary:
        self.library = build_library(
            self.scene, self.settings.library, cache_dir, self.velocity_limits,
            self.acceleration_limits, self._timed, log, should_stop)
        self._checked_motions = None  # made for the bins as they are
        return self.library

    # --- requests -----------------------------------------------------------------------------
    def _order(self, joint_names, values, what: str) -> np.ndarray:
        names = tuple(joint_names)
        if sorted(names) != sorted(self.arm.joint_names) or len(set(names)) != len(names):
            raise PlanningFailed(f"joint_names {list(names)} are not the arm's joints "
                                 f"{list(self.arm.joint_names)}")
        values = np.asarray(values, dtype=float)
        if values.shape != (len(names),):
            raise PlanningFailed(f"{what} has {values.size} values for {len(names)} joints")
        if not np.all(np.isfinite(values)):
            raise PlanningFailed(f"{what} contains NaN or Inf: {values.tolist()}")
        return values[[names.index(n) for n in self.arm.joint_names]]

    def _attached(self, held: str) -> AttachedBody | None:
        if held in ("", NOTHING):
            return None
        if held == ENVELOPE:
            return AttachedBody.envelope_of(self.cell.objects.values())
        if held.startswith("box:"):
            try:
                values = [float(v) for v in held[4:].split(",")]
                if len(values) not in (3, 4):
                    raise ValueError
            except ValueError:
                values = [float("nan")] * 3
            x, y, z = values[:3]
            yaw_deg = values[3] if len(values) == 4 else 0.0
            if not all(math.isfinite(v) and 0.0 < v <= 1.0 for v in (x, y, z)) or \
                    not (math.isfinite(yaw_deg) and abs(yaw_deg) <= 360.0):
                raise PlanningFailed(f"held {held!r} is not box:X,Y,Z[,YAW_DEG] with extents "
                                     "in (0, 1] m along the tool's x, y and z, turned by "
                                     "YAW_DEG (within +-360) about the tool's z")
            return AttachedBody.box("held box", x, y, z, math.radians(yaw_deg))
        model = self.cell.objects.get(held)
        if model is None:
            raise PlanningFailed(f"held object {held!r} is not 'none', 'envelope' or one of "
                                 f"the catalogue: {', '.join(self.cell.objects)}")
        return AttachedBody.of_model(model)

    def _check_configuration(self, q: np.ndarray, what: str, padding_m: float) -> None:
        scene = self.scene
        outside = np.flatnonzero((q < scene.lower_rad) | (q > scene.upper_rad))
        if outside.size:
            j = int(outside[0])
            raise PlanningFailed(
                f"{what}: {self.arm.joint_names[j]} = {q[j]:.4f} rad is outside its limits "
                f"[{scene.lower_rad[j]:.4f}, {scene.upper_rad[j]:.4f}]")
        collisions = scene.collisions(q, padding_m)
        if collisions:
            raise PlanningFailed(f"{what} is in collision: {collisions[0]}")

    def _check_trajectory(self, trajectory: TimedTrajectory, attached: AttachedBody | None,
                          padding_m: float = 0.0) -> None:
        """The final check every returned trajectory passes (see the module docstring)."""
        scene = self.scene
        spline = trajectory.spline()
        times = trajectory.times_s
        fractions = np.linspace(0.0, 1.0, 25)
        samples = (times[:-1, None] + np.diff(times)[:, None] * fractions[None, :]).ravel()
        velocity = np.max(np.abs(spline.derivative(1)(samples)) / self.velocity_limits)
        acceleration = np.max(np.abs(spline.derivative(2)(samples)) / self.acceleration_limits)
        if velocity > 1.0 + 1e-9 or acceleration > 1.0 + 1e-9:
            raise TimingFailed(f"trajectory reaches {100 * velocity:.1f} % of the velocity and "
                               f"{100 * acceleration:.1f} % of the acceleration limits")
        previous = scene.attached
        scene.attach(attached)
        try:
            for index, q in enumerate(trajectory.dense_positions(self.settings.check_step_rad)):
                if not scene.within_limits(q):
                    raise PlanningFailed(f"trajectory sample {index} leaves the joint limits")
                collisions = scene.collisions(q, padding_m, first_only=True)
                if collisions:
                    raise PlanningFailed(f"trajectory sample {index} collides: {collisions[0]}")
        finally:
            scene.attach(previous)

    def plan_joint(self, request: JointRequest) -> PlanResult:
        started = time.perf_counter()
        try:
            return self._plan_joint(request, started)
        except (NoPathFound, TimingFailed, PlanningFailed) as error:
            raise PlanningFailed(getattr(error, "reason", str(error)),
                                 time.perf_counter() - started) from error

    def _plan_joint(self, request: JointRequest, started: float) -> PlanResult:
        start = self._order(request.joint_names, request.start_rad, "start")
        goal = self._order(request.joint_names, request.goal_rad, "goal")
        attached = self._attached(request.held)
        if self.library is not None:
            start_name = self.library.name_of(start)
            goal_name = self.library.name_of(goal)
            motion = self.library.motion(start_name, goal_name) if start_name and goal_name \
                else None
            if motion is not None and (motion.carries_objects or attached is None) and \
                    self._still_clear(motion):
                trajectory = motion.trajectory
                if request.speed < 1.0:  # the same path, timed at the lower limits
                    trajectory = self._timed(trajectory.positions_rad, attached,
                                             speed=request.speed)
                return PlanResult(trajectory, "precomputed",
                                  time.perf_counter() - started, motion.path_length_rad,
                                  start_name, goal_name)
        previous = self.scene.attached
        self.scene.attach(attached)
        try:
            padding = self.settings.collision_padding_m
            self._check_configuration(start, "the start configuration", 0.0)
            self._check_configuration(goal, "the goal configuration", padding)
            budget = request.budget_s if request.budget_s is not None \
                else self.settings.online_budget_s
            if not math.isfinite(budget) or budget <= 0:
                raise PlanningFailed(f"planning budget {budget} s is not a positive number")
            path = plan_joint_path(
                start, goal, self.scene.lower_rad, self.scene.upper_rad,
                lambda q: self.scene.is_valid(q) or self._near_start(q, start), "rrt_connect",
                budget, self.settings.library.resolution_rad, simplify_budget_s=0.2,
                direct_first=True)
            trajectory = self._timed(path.waypoints_rad, attached, speed=request.speed)
        finally:
            self.scene.attach(previous)
        return PlanResult(trajectory, "online", time.perf_counter() - started, path.length_rad)

    def _near_start(self, q, start: np.ndarray) -> bool:
        """A start inside the padding (after a descend, say) may leave it: states within
        0.05 rad of the start only need to be collision-free, not padded."""
        q = np.asarray(q)
        return bool(np.max(np.abs(q - start)) < 0.05 and self.scene.is_valid(q, 0.0))

    def _timed(self, waypoints: np.ndarray, attached: AttachedBody | None,
               padding_m: float = 0.0, with_accelerations: bool = True,
               speed: float = 1.0) -> TimedTrajectory:
        last_error = None
        for step_rad in (0.1, 0.03, 0.01):
            trajectory = time_optimal(densify(waypoints, step_rad),
                                      self.velocity_limits * speed,
                                      self.acceleration_limits * speed,
                                      self.settings.sample_period_s, with_accelerations)
            try:
                self._check_trajectory(trajectory, attached, padding_m)
            except (PlanningFailed, TimingFailed) as error:
                last_error = error
                continue
            return trajectory
        raise PlanningFailed("the timed path fails its final check: "
                             f"{getattr(last_error, 'reason', last_error)}")

    def _timed_segments(self, positions: np.ndarray, waypoint_indices,
                        speed: float = 1.0,
                        attached: AttachedBody | None = None) -> TimedTrajectory:
        """Each piece up to a waypoint index timed on its own, at rest at its end (a sharp
        corner between two lines cannot be taken at speed while staying on both). Joined, the
        points carry no accelerations: the driver's cubic spline may change acceleration where
        the arm stops and goes on, which a quintic through those points could only do by
        overshooting. ``attached``: checked with that body held (via's joint move)."""
        if len(self._spans(waypoint_indices)) <= 1:
            return self._timed(positions, attached, speed=speed)
        return self._joined_at_rest(self._segment_parts(positions, waypoint_indices, speed,
                                                        attached))

    @staticmethod
    def _spans(waypoint_indices) -> list[tuple[int, int]]:
        bounds = [0, *waypoint_indices]
        return [(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]

    def _segment_parts(self, positions: np.ndarray, waypoint_indices, speed: float = 1.0,
                       attached: AttachedBody | None = None) -> list[TimedTrajectory]:
        """Each piece timed on its own (positions and velocities only, to be joined at
        rest)."""
        return [self._timed(positions[a:b + 1], attached, with_accelerations=False, speed=speed)
                for a, b in self._spans(waypoint_indices)]

    def _joined_at_rest(self, parts: list[TimedTrajectory]) -> TimedTrajectory:
        """Checked trajectories that each start and end at rest (positions and velocities:
        the driver's cubic spline), one after the other."""
        times, q, qd = [parts[0].times_s], [parts[0].positions_rad], [parts[0].velocities_rad_s]
        offset = parts[0].duration_s
        for part in parts[1:]:
            times.append(part.times_s[1:] + offset)
            q.append(part.positions_rad[1:])
            qd.append(part.velocities_rad_s[1:])
            offset += part.duration_s
        joined = TimedTrajectory(np.concatenate(times), np.vstack(q), np.vstack(qd), None,
                                 sum(p.ideal_duration_s for p in parts),
                                 min(p.velocity_scale for p in parts),
                                 min(p.acceleration_scale for p in parts))
        # Not checked again: each part passed its final check, and a cubic Hermite spline is
        # made interval by interval from the two knots at its ends, so the joined one is the
        # parts' splines end to end (re-checking it cost a fifth of an approach's planning).
        return joined

    def _check_held_beyond_contact(self, trajectory: TimedTrajectory,
                                   attached: AttachedBody) -> None:
        scene = self.scene
        start_m = scene.kinematics.tool_pose_world(trajectory.positions_rad[0])[:3, 3]
        scene.attach(attached)
        touches = scene.held_resting_on(trajectory.positions_rad[0], 0.0)
        for index, q in enumerate(trajectory.dense_positions(self.settings.check_step_rad)):
            moved_m = np.linalg.norm(scene.kinematics.tool_pose_world(q)[:3, 3] - start_m)
            if moved_m <= self.settings.held_contact_m:
                continue
            hits = [c for c in scene.collisions(q, 0.0)
                    if c.body_a.startswith("held") and not sliding_on(c, touches)]
            if hits:
                raise PlanningFailed(f"trajectory sample {index} collides: {hits[0]}")

    def plan_cartesian(self, request: CartesianRequest) -> PlanResult:
        """Straight tool lines from the start through each waypoint, at rest at each.

        With ``via`` (a named configuration), the first waypoint is reached by a joint move
        instead: to the configuration the straight tool line from ``via`` reaches it in (the
        posture the usual approach from there has), on which the tool never goes lower than
        that waypoint, so it comes down onto it from above. Used to go from over one bin to
        just above a pick in the other without stopping over that bin first. The planner
        knows the bins, not what lies in them: the requester puts that first waypoint above
        everything it has seen there.

        With ``blend_m`` > 0 the arm does not stop at the waypoints between the first and the
        last (nor where via's joint move ends): it leaves each path at most ``blend_m`` of
        tool travel before the corner and joins the next at most that far after it, and the
        whole is timed in one go (blending.py). Below a via waypoint the tool then comes down
        onto the next line on that curve, up to ``blend_m`` lower than the waypoint."""
        started = time.perf_counter()
        try:
            return self._plan_cartesian(request, started)
        except (TimingFailed, PlanningFailed) as error:
            raise PlanningFailed(getattr(error, "reason", str(error)),
                                 time.perf_counter() - started,
                                 getattr(error, "fraction", 0.0)) from error

    def _plan_cartesian(self, request: CartesianRequest, started: float) -> PlanResult:
        start = self._order(request.joint_names, request.start_rad, "start")
        if not request.waypoints_world:
            raise PlanningFailed("a Cartesian request needs at least one waypoint")
        for index, pose in enumerate(request.waypoints_world):
            pose = np.asarray(pose, dtype=float)
            if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
                raise PlanningFailed(f"waypoint {index} is not a finite pose")
            rotation = pose[:3, :3]
            if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-6):
                raise PlanningFailed(f"waypoint {index} has a non-unit orientation quaternion")
        attached = self._attached(request.held)
        previous = self.scene.attached
        self.scene.attach(None)
        try:
            self._check_configuration(start, "the start configuration", 0.0)
            self.scene.attach(attached)
            waypoints = list(request.waypoints_world)
            lead_path = None  # the joint move onto the first waypoint (via)
            line_start = start
            if request.via:
                lead_path = self._joint_move_onto(start, waypoints[0], request)
                line_start, waypoints = lead_path[-1], waypoints[1:]
            line = self._line(line_start, waypoints) if waypoints else None
            trajectory, corners_rounded = self._rounded(lead_path, line, request)
            if trajectory is None and lead_path is None:
                trajectory = self._timed_segments(line.positions_rad, line.waypoint_indices,
                                                  request.speed)
            elif trajectory is None:
                lead = self._timed(lead_path, self.scene.attached, with_accelerations=False,
                                   speed=request.speed)
                trajectory = lead if line is None else self._joined_at_rest([
                    lead, *self._segment_parts(line.positions_rad, line.waypoint_indices,
                                               request.speed)])
            if attached is not None:  # the held body's own final check, past its contact zone
                self._check_held_beyond_contact(trajectory, attached)
        finally:
            self.scene.attach(previous)
        positions = trajectory.positions_rad
        length = float(np.sum(np.linalg.norm(np.diff(positions, axis=0), axis=1)))
        return PlanResult(trajectory, "cartesian", time.perf_counter() - started, length,
                          corners_rounded=corners_rounded)

    def _rounded(self, lead_path, line, request: CartesianRequest):
        """With ``blend_m``: the via joint move (``lead_path``, its waypoints) and the lines
        end to end with their corners rounded (blending.py), timed without stopping there,
        and how many corners were rounded; (None, 0) where none could be or the rounded path
        fails its check (then the corners are taken at rest, as without blend_m)."""
        if request.blend_m <= 0.0:
            return None, 0
        pieces, corners = [], []
        if lead_path is not None:
            pieces.append(densify(np.asarray(lead_path), LEAD_STEP_RAD))
        if line is not None:
            offset = len(pieces[0]) - 1 if pieces else 0
            if pieces:
                corners.append(offset)
            pieces.append(line.positions_rad[1:] if pieces else line.positions_rad)
            corners.extend(offset + k for k in line.waypoint_indices[:-1])
        positions = np.vstack(pieces)
        kinematics = self.scene.kinematics
        rounded = round_corners(positions, corners,
                                lambda q: kinematics.tool_pose_world(q)[:3, 3], request.blend_m)
        if not rounded.rounded:
            return None, 0
        attached = self.scene.attached if lead_path is not None else None
        ends = [*rounded.sharp_indices, len(rounded.positions_rad) - 1]
        try:
            return self._timed_segments(rounded.positions_rad, ends, request.speed,
                                        attached), rounded.rounded
        except (PlanningFailed, TimingFailed):
            return None, 0

    def _line(self, start: np.ndarray, waypoints: list, what: str = "the line"):
        line = straight_line_path(
            self.scene, start, waypoints,
            self.settings.cartesian_step_m, self.settings.cartesian_step_rad,
            self.settings.cartesian_max_joint_step_rad, self.settings.held_contact_m,
            self.settings.cartesian_padding_m)
        if line.fraction < 1.0:
            raise PlanningFailed(
                f"Cartesian path achieved {100 * line.fraction:.1f} % of {what}: "
                f"{line.stop_reason}", fraction=line.fraction)
        return line

    def _ik_posture(self, pose_world: np.ndarray, seed_rad: np.ndarray, why: str) -> np.ndarray:
        """A collision-free configuration (at the collision padding) with the tool at
        ``pose_world``, the IK solution nearest ``seed_rad`` over random restarts; ``why`` no
        straight line got there is the failure's reason where there is none."""
        scene = self.scene
        padding_m = self.settings.collision_padding_m
        try:
            return solve_with_restarts(
                scene.kinematics, pose_world, seed_rad, scene.lower_rad, scene.upper_rad,
                is_valid=lambda q: scene.is_valid(q, padding_m))
        except IkFailure as failure:
            raise PlanningFailed(f"{why}; nor any other posture: {failure.reason}",
                                 fraction=0.0) from failure

    def _joint_move_onto(self, start: np.ndarray, pose_world: np.ndarray,
                         request: CartesianRequest) -> np.ndarray:
        """The joint move of ``via`` (its waypoints, untimed): from ``start`` to the
        configuration the straight tool line from the named configuration reaches
        ``pose_world`` in, the tool never below that pose on the way. Where that line cannot
        reach it (a joint at its limit or a jump on the way), to the collision-free IK
        solution nearest where the line stopped: the pose itself may be reachable in another
        posture of the redundant arm (``ik_posture``)."""
        configurations = self.library.configurations if self.library is not None else {}
        if request.via not in configurations:
            raise PlanningFailed(f"via={request.via!r} is not a named configuration "
                                 f"({', '.join(sorted(configurations)) or 'no library yet'})")
        # Only its end is used, but at the steps of an executed line: the redundant arm's
        # posture there depends on them. At these it is the usual descend's at that point
        # exactly; at 4 times the step it was 0.0004 rad off.
        lead_in = straight_line_path(
            self.scene, configurations[request.via], [pose_world],
            self.settings.cartesian_step_m, self.settings.cartesian_step_rad,
            self.settings.cartesian_max_joint_step_rad, padding_m=0.0)
        if lead_in.fraction < 1.0:
            goal = self._ik_posture(pose_world, lead_in.positions_rad[-1], (
                f"the line from {request.via} to the first waypoint achieved "
                f"{100 * lead_in.fraction:.1f} %: {lead_in.stop_reason}"))
        else:
            goal = lead_in.positions_rad[-1]
        self._check_configuration(goal, "the first waypoint's configuration",
                                  self.settings.collision_padding_m)
        lowest_z_m = float(pose_world[2, 3]) - 1e-3
        kinematics = self.scene.kinematics

        def valid(q):
            q = np.asarray(q)
            if kinematics.tool_pose_world(q)[2, 3] < lowest_z_m:
                return False
            return self.scene.is_valid(q) or self._near_start(q, start)
        budget = request.budget_s if request.budget_s is not None \
            else self.settings.online_budget_s
        try:
            path = plan_joint_path(start, goal, self.scene.lower_rad, self.scene.upper_rad,
                                   valid, "rrt_connect", budget,
                                   self.settings.library.resolution_rad, simplify_budget_s=0.2,
                                   direct_first=True)
        except NoPathFound as error:
            raise PlanningFailed(f"no joint move onto the first waypoint: {error.reason}") \
                from error
        return np.asarray(path.waypoints_rad)
