"""Named configurations and the motions precomputed between them, cached on disk.

Named configurations: ``home`` (the description's), and for each bin ``above_<bin>`` (tool
pointing down over the bin centre) plus ``above_<bin>_<k>`` spread over the bin, all at a height
where the worst-case held envelope clears the rim. Motions between every source and target
configuration are planned once with that envelope attached (valid for any held object, and
reversed for the empty return): the straight joint segment where it is free (the optimum RRT*'s
simplified paths reach), RRT* where it is not; simplified, time-parameterized, and stored in
``<cache_dir>/motion_library_<key>.npz``. The key hashes everything a plan depends on — the
robot model, the limits, the bin poses, the table, the envelope, the configurations and the
planner settings — so a restart or a repeated scene plans nothing.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass

import numpy as np

from cell_core.errors import CellError
from cell_core.poses import matrix_from_xyz_rpy
from cell_core.robot_model import arm_with_tool_urdf
from planner_node.inverse_kinematics import IkFailure, solve
from planner_node.ompl_adapter import DIRECT, NoPathFound, PlanningStopped, plan_joint_path
from planner_node.planning_scene import AttachedBody, PlanningScene
from planner_node.time_parameterization import TimedTrajectory

LIBRARY_VERSION = 2  # 2: timings at the fractions of the limits found per motion (not a schedule)
YAW_CANDIDATES_DEG = tuple(range(-180, 180, 15))


class LibraryError(CellError):
    pass


@dataclass(frozen=True)
class LibrarySettings:
    grid_points_per_bin: int  # 1 (centre only) or 5 (centre and four quadrants)
    clearance_m: float  # envelope bottom above the rim [m]
    rrt_star_budget_s: float
    simplify_budget_s: float
    resolution_rad: float
    padding_m: float


@dataclass(frozen=True)
class StoredMotion:
    start: str
    goal: str
    trajectory: TimedTrajectory
    path_length_rad: float
    carries_objects: bool  # planned with the worst-case envelope attached


@dataclass
class LibraryReport:
    key: str
    source: str  # "cache" or "planned"
    rrt_star_runs: int
    motions: int
    time_s: float
    path: str
    direct_motions: int = 0  # pairs whose straight joint segment was free (no RRT* run)


def _down_pose(xyz, yaw_rad: float) -> np.ndarray:
    return matrix_from_xyz_rpy(xyz, (np.pi, 0.0, yaw_rad))


def _grid_offsets(bin_pose, count: int) -> list[tuple[float, float]]:
    if count == 1:
        return [(0.0, 0.0)]
    length, width, _ = bin_pose.inner_size_m
    quarter = [(sx * length / 4, sy * width / 4) for sx in (1, -1) for sy in (1, -1)]
    return [(0.0, 0.0)] + quarter


def named_configurations(scene: PlanningScene, settings: LibrarySettings,
                         envelope: AttachedBody) -> dict[str, np.ndarray]:
    """Tool-down configurations over each bin, chosen (over tool yaw, the suction cup being
    symmetric) closest to a seed that faces the bin, so transfers rotate the wrist little."""
    cell = scene.cell
    home = np.array(cell.arm.home_positions_rad)
    configurations = {"home": home}
    previous = scene.attached
    scene.attach(envelope)
    try:
        for name, description in cell.bins.items():
            pose = scene.bin_poses[name]
            rim_z = description.floor_thickness_m + pose.inner_size_m[2]
            height_m = rim_z + envelope.length_m + settings.clearance_m
            seed = home.copy()
            seed[0] = np.arctan2(pose.center_xy_m[1], pose.center_xy_m[0])
            rotation = pose.matrix[:2, :2]
            for k, offset in enumerate(_grid_offsets(pose, settings.grid_points_per_bin)):
                xy = np.array(pose.center_xy_m) + rotation @ np.array(offset)
                label = f"above_{name}" if k == 0 else f"above_{name}_{k}"
                configurations[label] = _best_down_configuration(scene, (*xy, height_m), seed,
                                                                 label)
                if k == 0:
                    seed = configurations[label]
    finally:
        scene.attach(previous)
    return configurations


def _best_down_configuration(scene: PlanningScene, xyz, seed: np.ndarray,
                             label: str) -> np.ndarray:
    best = None
    for yaw_deg in YAW_CANDIDATES_DEG:
        try:
            q = solve(scene.kinematics, _down_pose(xyz, np.radians(yaw_deg)), seed,
                      scene.lower_rad, scene.upper_rad)
        except IkFailure:
            continue
        if not scene.is_valid(q):
            continue
        cost = float(np.linalg.norm(q - seed))
        if best is None or cost < best[0]:
            best = (cost, q)
    if best is None:
        raise LibraryError(f"no collision-free tool-down configuration for {label} at "
                           f"{np.round(xyz, 3).tolist()} m (bin out of reach?)")
    return best[1]


def library_key(scene: PlanningScene, settings: LibrarySettings, envelope: AttachedBody,
                configurations: dict[str, np.ndarray], velocity_limits, acceleration_limits,
                planner_tag: str) -> str:
    cell = scene.cell
    content = {
        "version": LIBRARY_VERSION,
        "planner": planner_tag,
        "urdf_sha256": hashlib.sha256(arm_with_tool_urdf(cell.arm).encode()).hexdigest(),
        "base_pose": asdict(cell.arm.base_pose),
        "joint_limits": [scene.lower_rad.round(9).tolist(), scene.upper_rad.round(9).tolist()],
        "velocity_limits": np.round(velocity_limits, 9).tolist(),
        "acceleration_limits": np.round(acceleration_limits, 9).tolist(),
        "table": asdict(cell.table),
        "bins": {n: [np.round(p.center_xy_m, 6).tolist(), round(p.yaw_rad, 6),
                     np.round(p.inner_size_m, 6).tolist(), cell.bins[n].wall_thickness_m,
                     cell.bins[n].floor_thickness_m] for n, p in scene.bin_poses.items()},
        "envelope": asdict(envelope),
        "configurations": {n: np.round(q, 9).tolist() for n, q in configurations.items()},
        "settings": asdict(settings),
    }
    blob = json.dumps(content, sort_keys=True, default=float).encode()
    return hashlib.sha256(blob).hexdigest()[:20]


def motion_pairs(configurations: dict[str, np.ndarray]) -> list[tuple[str, str, bool]]:
    """(start, goal, with_envelope) of the motions planned: every source-side to every
    target-side configuration with the envelope attached (so they carry any object), and home
    to the centre of each bin with nothing held (the run's first move). Each is also stored
    reversed."""
    source = [n for n in configurations if n.startswith("above_source")]
    target = [n for n in configurations if n.startswith("above_target")]
    pairs = [(s, t, True) for s in source for t in target]
    pairs += [("home", n, False) for n in ("above_source", "above_target")
              if n in configurations]
    return pairs


class MotionLibrary:
    """Lookup of precomputed motions by (start, goal) configuration."""

    def __init__(self, configurations: dict[str, np.ndarray], motions: list[StoredMotion],
                 report: LibraryReport):
        self.configurations = configurations
        self.report = report
        self._motions = {(m.start, m.goal): m for m in motions}

    def name_of(self, positions_rad: np.ndarray, tolerance_rad: float = 1e-3) -> str | None:
        for name, q in self.configurations.items():
            if np.max(np.abs(q - positions_rad)) <= tolerance_rad:
                return name
        return None

    def motion(self, start: str, goal: str) -> StoredMotion | None:
        return self._motions.get((start, goal))

    def drop(self, start: str, goal: str) -> None:
        """The motion ``start -> goal`` is no longer one to use (the bins moved into it)."""
        self._motions.pop((start, goal), None)

    @property
    def motions(self) -> list[StoredMotion]:
        return list(self._motions.values())


def _save(path: str, configurations, motions: list[StoredMotion]) -> None:
    arrays = {}
    manifest = {"configurations": {n: q.tolist() for n, q in configurations.items()},
                "motions": []}
    for index, motion in enumerate(motions):
        t = motion.trajectory
        manifest["motions"].append({
            "start": motion.start, "goal": motion.goal, "path_length_rad": motion.path_length_rad,
            "carries_objects": motion.carries_objects,
            "ideal_duration_s": t.ideal_duration_s, "velocity_scale": t.velocity_scale,
            "acceleration_scale": t.acceleration_scale})
        for field in ("times_s", "positions_rad", "velocities_rad_s", "accelerations_rad_s2"):
            arrays[f"{index}_{field}"] = getattr(t, field)
    arrays["manifest"] = np.array(json.dumps(manifest))
    partial = f"{path}.{os.getpid()}.tmp.npz"
    np.savez_compressed(partial, **arrays)
    os.replace(partial, path)


def _load(path: str) -> tuple[dict, list[StoredMotion]]:
    with np.load(path) as data:
        manifest = json.loads(str(data["manifest"]))
        motions = []
        for index, entry in enumerate(manifest["motions"]):
            trajectory = TimedTrajectory(
                *(data[f"{index}_{f}"] for f in ("times_s", "positions_rad", "velocities_rad_s",
                                                 "accelerations_rad_s2")),
                ideal_duration_s=entry["ideal_duration_s"],
                velocity_scale=entry["velocity_scale"],
                acceleration_scale=entry["acceleration_scale"])
            motions.append(StoredMotion(entry["start"], entry["goal"], trajectory,
                                        entry["path_length_rad"], entry["carries_objects"]))
    configurations = {n: np.array(q) for n, q in manifest["configurations"].items()}
    return configurations, motions


def build_library(scene: PlanningScene, settings: LibrarySettings, cache_dir: str,
                  velocity_limits, acceleration_limits, timed,
                  log=print, should_stop=None) -> MotionLibrary:
    """Load the library for this scene from the cache, or plan it and store it.

    ``should_stop()`` true (the node shutting down) abandons the build with
    ``PlanningStopped`` within one pair (checked between pairs and inside RRT* runs); nothing
    half-built is stored.

    ``timed(waypoints, attached)`` is the planner's time parameterization with its final check
    (limits and collisions along the executed spline); it raises when a path cannot be made a
    trajectory that is safe to return.
    """
    started = time.perf_counter()
    envelope = AttachedBody.envelope_of(scene.cell.objects.values())
    configurations = named_configurations(scene, settings, envelope)
    key = library_key(scene, settings, envelope, configurations, velocity_limits,
                      acceleration_limits, planner_tag="ompl-direct|rrt_star+toppra")
    path = os.path.join(cache_dir, f"motion_library_{key}.npz") if cache_dir else ""
    if path and os.path.isfile(path):
        try:
            stored_configurations, motions = _load(path)
        except (OSError, ValueError, KeyError) as error:
            log(f"motion library cache {path} is unreadable ({error}); planning it again")
        else:
            report = LibraryReport(key, "cache", 0, len(motions),
                                   time.perf_counter() - started, path)
            return MotionLibrary(stored_configurations, motions, report)
    motions: list[StoredMotion] = []
    runs = direct = 0
    previous = scene.attached
    try:
        for start, goal, with_envelope in motion_pairs(configurations):
            if should_stop is not None and should_stop():
                raise PlanningStopped(f"library build stopped before {start} -> {goal}: "
                                      "the node is shutting down")
            attached = envelope if with_envelope else None
            scene.attach(attached)
            joint_path = None
            for factor in (1, 2, 4):  # a hard pair gets more time rather than no motion
                try:
                    joint_path = plan_joint_path(
                        configurations[start], configurations[goal], scene.lower_rad,
                        scene.upper_rad, scene.is_valid, "rrt_star",
                        factor * settings.rrt_star_budget_s, settings.resolution_rad,
                        settings.simplify_budget_s, should_stop=should_stop,
                        direct_first=factor == 1)
                    runs += joint_path.algorithm != DIRECT
                    break
                except NoPathFound as failure:
                    runs += 1
                    log(f"{start} -> {goal}: {failure.reason}; trying again with more time")
            if joint_path is None:
                raise LibraryError(f"RRT* found no motion {start} -> {goal} in "
                                   f"{7 * settings.rrt_star_budget_s:.1f} s")
            forward = timed(joint_path.waypoints_rad, attached)
            backward = timed(joint_path.waypoints_rad[::-1], attached)
            motions.append(StoredMotion(start, goal, forward, joint_path.length_rad,
                                        with_envelope))
            motions.append(StoredMotion(goal, start, backward, joint_path.length_rad,
                                        with_envelope))
            direct += joint_path.algorithm == DIRECT
            log(f"planned {start} -> {goal} ({joint_path.algorithm}): "
                f"{joint_path.length_rad:.2f} rad, {forward.duration_s:.2f} s")
    finally:
        scene.attach(previous)
    if path:
        os.makedirs(cache_dir, exist_ok=True)
        _save(path, configurations, motions)
    report = LibraryReport(key, "planned", runs, len(motions), time.perf_counter() - started,
                           path, direct_motions=direct)
    return MotionLibrary(configurations, motions, report)
