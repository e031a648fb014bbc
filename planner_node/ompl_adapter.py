"""The one module that talks to OMPL (PyPI ``ompl`` 2.x, nanobind bindings).

Joint-space planning between two configurations: RRT* (asymptotically optimal, path length
objective) for the precomputed motions, RRTConnect for fast online queries; both followed by
OMPL's own path simplifier (shortcutting and B-spline smoothing that keep validity). Either may
first check the straight joint-space segment with OMPL's motion validator: where it is free it is
the optimum of the path-length objective, which RRT* only approaches (and its simplified paths
between our bins were that segment). States come from ``space.allocState()``; the validity
checker is a plain callable.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import ompl.base as ob
import ompl.geometric as og
import ompl.util as ou

from cell_core.errors import CellError

ou.setLogLevel(ou.LogLevel.LOG_WARN)
# OMPL takes one process-wide seed, before its first random draw: runs repeat exactly.
ou.RNG.setSeed(1)

ALGORITHMS = ("rrt_star", "rrt_connect")
DIRECT = "direct"  # JointPath.algorithm of a free straight segment


class NoPathFound(CellError):
    def __init__(self, reason: str, planning_time_s: float):
        self.reason = reason
        self.planning_time_s = planning_time_s
        super().__init__(reason)


class PlanningStopped(CellError):
    """The node is shutting down: a plan in progress was abandoned."""


@dataclass(frozen=True)
class JointPath:
    waypoints_rad: np.ndarray  # (N, dof), first = start, last = goal
    algorithm: str
    planning_time_s: float
    length_rad: float  # sum of Euclidean joint-space segment lengths


def path_length_rad(waypoints_rad: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(waypoints_rad, axis=0), axis=1)))


def plan_joint_path(start_rad, goal_rad, lower_rad, upper_rad, is_valid, algorithm: str,
                    time_budget_s: float, resolution_rad: float = 0.01,
                    simplify_budget_s: float = 0.5, rrt_range_rad: float = 0.0,
                    should_stop=None, direct_first: bool = False) -> JointPath:
    """A collision-free joint path from start to goal, or ``NoPathFound`` with the reason.

    ``direct_first``: check the straight segment first (every ``resolution_rad``, as the
    planner's edges are) and return it, with ``algorithm`` "direct", where it is free.

    ``resolution_rad`` is the largest joint-space step between checked states on an edge.
    RRT* uses the whole ``time_budget_s`` to improve the path; RRTConnect returns its first.
    ``should_stop()`` true ends the search early with ``PlanningStopped``. It is evaluated in the
    planning thread at each of the planner's checks: OMPL's periodic form evaluates it on a thread
    of its own, which waits for the GIL the planning thread holds and deadlocks at the end of the
    solve.
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; one of {ALGORITHMS}")
    started = time.perf_counter()
    dof = len(start_rad)
    space = ob.RealVectorStateSpace(dof)
    bounds = ob.RealVectorBounds(dof)
    for j in range(dof):
        bounds.setLow(j, float(lower_rad[j]))
        bounds.setHigh(j, float(upper_rad[j]))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    setup.setStateValidityChecker(lambda state: bool(is_valid([state[j] for j in range(dof)])))
    information = setup.getSpaceInformation()
    information.setStateValidityCheckingResolution(resolution_rad / space.getMaximumExtent())
    start, goal = space.allocState(), space.allocState()
    for j in range(dof):
        start[j] = float(start_rad[j])
        goal[j] = float(goal_rad[j])
    setup.setStartAndGoalStates(start, goal)
    if direct_first:
        information.setup()
        if information.isValid(start) and information.checkMotion(start, goal):
            waypoints = np.array([np.asarray(start_rad, float), np.asarray(goal_rad, float)])
            return JointPath(waypoints, DIRECT, time.perf_counter() - started,
                             path_length_rad(waypoints))
    if algorithm == "rrt_star":
        planner = og.RRTstar(information)
        setup.setOptimizationObjective(ob.PathLengthOptimizationObjective(information))
    else:
        planner = og.RRTConnect(information)
    if rrt_range_rad > 0:
        planner.setRange(rrt_range_rad)
    setup.setPlanner(planner)
    if should_stop is None:
        solved = setup.solve(time_budget_s)
    else:
        solved = setup.solve(ob.plannerOrTerminationCondition(
            ob.timedPlannerTerminationCondition(time_budget_s),
            ob.PlannerTerminationCondition(lambda: bool(should_stop()))))
        if should_stop():
            raise PlanningStopped(f"{algorithm} stopped: the node is shutting down")
    if not solved or not setup.haveExactSolutionPath():
        raise NoPathFound(
            f"{algorithm} found no collision-free path in {time_budget_s:.2f} s "
            f"(status: {solved})", time.perf_counter() - started)
    if simplify_budget_s > 0:
        setup.simplifySolution(simplify_budget_s)
    path = setup.getSolutionPath()
    waypoints = np.array([[path.getState(i)[j] for j in range(dof)]
                          for i in range(path.getStateCount())])
    waypoints[0], waypoints[-1] = np.asarray(start_rad), np.asarray(goal_rad)
    if not all(math.isfinite(v) for v in waypoints.ravel()):
        raise NoPathFound(f"{algorithm} returned a non-finite path",
                          time.perf_counter() - started)
    return JointPath(waypoints, algorithm, time.perf_counter() - started,
                     path_length_rad(waypoints))
