"""planner_node over DDS with the real sim_bridge_node: 200 random reachable requests are
planned, checked independently, and executed by the driver; a restart plans nothing."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray
from sensor_msgs.msg import JointState

from benchmarks.trajectory_audit import IndependentChecker, first_violation
from cell_core.description import BinPose
from cell_core.hermite import hermite_spline
from cell_core.kinematics import ArmKinematics
from cell_core.msg_to_numpy import time_to_seconds
from cell_core.numpy_to_msg import joint_trajectory_msg, matrix_to_pose_msg, seconds_to_time
from cell_core.robot_model import joint_position_limits

REQUEST_COUNT = 200
ARRIVAL_TOLERANCE_RAD = 0.01


def check_trajectory(msg, cell, checker, lower, upper) -> np.ndarray:
    """Limits and collisions along the spline the driver executes; returns the final q."""
    arm = cell.arm
    assert list(msg.joint_names) == list(arm.joint_names)
    times = np.array([time_to_seconds(p.time_from_start) for p in msg.points])
    q = np.array([p.positions for p in msg.points])
    qd = np.array([p.velocities for p in msg.points])
    qdd = np.array([p.accelerations for p in msg.points])
    spline = hermite_spline(times, q, qd, qdd)
    problem = first_violation(spline, times[-1], lower, upper,
                              np.array(arm.velocity_limits_rad_s),
                              np.array(arm.acceleration_limits_rad_s2), checker)
    assert problem is None, problem
    return q[-1]


def random_point_in_bin(cell, name, rng):
    bin_pose = cell.bins[name].nominal
    length, width, _ = bin_pose.inner_size_m
    local = np.array([rng.uniform(-1, 1) * (length / 2 - 0.07),
                      rng.uniform(-1, 1) * (width / 2 - 0.07)])
    return np.array(bin_pose.center_xy_m) + bin_pose.matrix[:2, :2] @ local


class Requests:
    def __init__(self, probe, planner, cell):
        self.probe, self.planner, self.cell = probe, planner, cell
        self.counter = itertools.count(1)

    def _stamp(self):
        return seconds_to_time(1000.0 + next(self.counter) * 1e-3)

    def joint(self, start, goal, options=""):
        msg = joint_trajectory_msg(self.cell.arm.joint_names, [0.0, 1.0], [start, goal],
                                   [np.zeros(7), np.zeros(7)])
        msg.header.stamp = self._stamp()
        msg.header.frame_id = options
        self.planner.joint_pub.publish(msg)
        return self.planner.key(msg.header.stamp)

    def cartesian(self, start, poses, options=""):
        stamp = self._stamp()
        waypoints = PoseArray()
        waypoints.header.stamp, waypoints.header.frame_id = stamp, "world"
        waypoints.poses = [matrix_to_pose_msg(p) for p in poses]
        state = JointState()
        state.header.stamp, state.header.frame_id = stamp, options
        state.name = list(self.cell.arm.joint_names)
        state.position = [float(v) for v in start]
        self.planner.waypoints_pub.publish(waypoints)
        self.planner.start_pub.publish(state)
        return self.planner.key(stamp)


def execute(probe, msg, final_q) -> list:
    """Send the planner's trajectory to the driver to start now (stamp 0, as the task node
    will), wait for arrival; return the joint states of the execution."""
    rejected = int(probe.controller_status().get("rejected", "0"))
    duration_s = time_to_seconds(msg.points[-1].time_from_start)
    start_s = probe.clock_s  # the driver starts it on receipt, a little later
    msg.header.stamp = seconds_to_time(0.0)
    probe.trajectory_pub.publish(msg)

    def arrived(state):
        return (state[0] >= start_s + duration_s
                and np.max(np.abs(state[1] - final_q)) < ARRIVAL_TOLERANCE_RAD
                and np.max(np.abs(state[2])) < 2e-3)
    try:
        probe.wait_for(lambda: arrived(probe.last_joint_state()), 60.0, "arrival")
    except TimeoutError as error:
        raise AssertionError(f"{error}; controller: {probe.controller_status()}") from error
    assert int(probe.controller_status().get("rejected", "0")) == rejected
    return probe.joint_states_since(start_s)


def line_deviation_m(kinematics, states, start_pose, end_pose) -> float:
    axis = end_pose[:3, 3] - start_pose[:3, 3]
    axis /= np.linalg.norm(axis)
    worst = 0.0
    for _, q, _ in states:
        offset = kinematics.tool_pose_world(q)[:3, 3] - start_pose[:3, 3]
        worst = max(worst, float(np.linalg.norm(offset - axis * (offset @ axis))))
    return worst


@pytest.mark.timeout(1200)  # ~200 s alone on 2 cores; more when the machine is busy
def test_200_random_requests_are_safe_and_executed(cell_factory, cell, tmp_path):
    rng = np.random.default_rng(2026)
    kinematics = ArmKinematics(cell.arm)
    checker = IndependentChecker(cell)
    limits = np.array(joint_position_limits(cell.arm))
    lower, upper = limits[:, 0], limits[:, 1]
    results = {"precomputed": 0, "online": 0, "cartesian": 0}
    failures, executed_deviation_m = [], []
    with cell_factory(tmp_path / "cache") as (probe, planner, _):
        configurations = {k.split("/", 1)[1]: np.array([float(v) for v in value.split(",")])
                          for k, value in planner.library.items()
                          if k.startswith("configuration/")}
        requests = Requests(probe, planner, cell)

        def current():
            return probe.last_joint_state()[1]

        def run(key, expect_source=None, line=None):
            answer = planner.answer(key)
            status = answer["status"]
            if status["result"] != "ok":
                failures.append(status["reason"])
                return False
            assert expect_source is None or status["source"] == expect_source, status
            results[status["source"]] += 1
            final_q = check_trajectory(answer["trajectory"], cell, checker, lower, upper)
            states = execute(probe, answer["trajectory"], final_q)
            if line is not None:
                executed_deviation_m.append(line_deviation_m(kinematics, states, *line))
            return True

        # From home to the source bin: the precomputed first move.
        run(requests.joint(current(), configurations["above_source"]), "precomputed")
        bin_name = "source"
        while sum(results.values()) + len(failures) < REQUEST_COUNT:
            other = "target" if bin_name == "source" else "source"
            top = kinematics.tool_pose_world(current())
            bottom = top.copy()
            bottom[:2, 3] = random_point_in_bin(cell, bin_name, rng)
            bottom[2, 3] = rng.uniform(0.06, 0.2)
            run(requests.cartesian(current(), [bottom]), "cartesian", (top, bottom))
            lifted = kinematics.tool_pose_world(current())
            up = lifted.copy()
            up[2, 3] = rng.uniform(0.3, 0.45)
            run(requests.cartesian(current(), [up], "held=cube"), "cartesian", (lifted, up))
            goal_bin = other if rng.uniform() < 0.5 else bin_name
            run(requests.joint(current(), configurations[f"above_{goal_bin}"], "held=cube"),
                "online")
            if goal_bin == bin_name:
                run(requests.joint(current(), configurations[f"above_{other}"],
                                   "held=envelope"), "precomputed")
            bin_name = other
    assert len(failures) <= REQUEST_COUNT // 50, failures
    assert min(results.values()) >= 20, results
    print(f"\nrequests: {results}, failures: {len(failures)} {failures[:3]}; executed Cartesian "
          f"deviation max {1000 * max(executed_deviation_m):.2f} mm, p50 "
          f"{1000 * np.median(executed_deviation_m):.2f} mm")
    assert max(executed_deviation_m) < 0.002


@pytest.mark.parametrize("bad, reason", [
    ({"goal": "nan"}, "NaN"),
    ({"options": "held=anvil"}, "not 'none', 'envelope'"),
    ({"options": "pace=3"}, "unknown option"),
    ({"start": "far"}, "from the current state"),
    ({"options": "blend_m=0.02"}, "blend_m=0.02 is for Cartesian requests"),
])
def test_bad_requests_get_a_failure_with_the_reason(cell_factory, cell, tmp_path, bad, reason):
    with cell_factory(tmp_path / "cache") as (probe, planner, _):
        requests = Requests(probe, planner, cell)
        q = probe.last_joint_state()[1]
        start = q + 0.5 if bad.get("start") == "far" else q
        goal = q * np.nan if bad.get("goal") == "nan" else q + 0.1
        answer = planner.answer(requests.joint(start, goal, bad.get("options", "")))
        assert answer["status"]["result"] == "failed"
        assert reason in answer["status"]["reason"]
        assert "trajectory" not in answer
        # The node carries on: a good request right after is answered.
        good = planner.answer(requests.joint(q, q + 0.1))
        assert good["status"]["result"] == "ok", good["status"]


def test_restart_takes_the_library_from_the_cache(cell_factory, cell, tmp_path):
    cache = tmp_path / "cache"
    with cell_factory(cache, sim=False) as (_, planner, _):
        first = dict(planner.library)
    assert first["source"] == "planned" and int(first["motions"]) == 6
    assert int(first["direct_motions"]) + int(first["rrt_star_runs"]) >= 3
    with cell_factory(cache, sim=False) as (probe, planner, _):
        second = dict(planner.library)
        assert second["source"] == "cache" and second["rrt_star_runs"] == "0"
        assert second["cache_key"] == first["cache_key"]
        source = np.array([float(v) for v in second["configuration/above_source"].split(",")])
        target = np.array([float(v) for v in second["configuration/above_target"].split(",")])
        requests = Requests(probe, planner, cell)
        times = []
        for _ in range(20):
            answer = planner.answer(requests.joint(source, target, "held=envelope;start=planned"))
            assert answer["status"]["source"] == "precomputed"
            times.append(float(answer["status"]["answer_time_ms"]))
        assert np.median(times) < 5.0, times



def test_a_bin_perception_measures_somewhere_else_is_planned_against(cell_factory, cell,
                                                                      tmp_path):
    """perception/bins says a bin moved while the planner runs (a scene reset, a bin swapped):
    the next requests are planned against it where it is now; the library's motions that now
    reach into it are planned online (here refused: the goal is inside the new wall), the
    others stay precomputed."""
    nominal = {name: cell.bins[name].nominal for name in cell.bins}
    source = nominal["source"]
    wall_xy = np.array(source.center_xy_m) - 0.5 * source.inner_size_m[0] * np.array(
        [np.cos(source.yaw_rad), np.sin(source.yaw_rad)])
    swapped = BinPose(tuple(float(v) for v in wall_xy), source.yaw_rad,
                      (source.inner_size_m[0], source.inner_size_m[1],
                       source.inner_size_m[2] + 0.3))
    # The probe is perception here: the bins as measured at the start, latched.
    with cell_factory(tmp_path / "cache", sim=False, bins=nominal,
                      planner_params={"bins_from_perception": True, "bins_wait_s": 30.0}) \
            as (probe, planner, nodes):
        library = dict(planner.library)
        assert library["bins_source"] == "perception"
        configuration = {name: np.array([float(v) for v in library[f"configuration/{name}"]
                                         .split(",")])
                         for name in ("home", "above_source", "above_target")}
        requests = Requests(probe, planner, cell)

        def plan(start, goal):
            return planner.answer(requests.joint(configuration[start], configuration[goal],
                                                 "start=planned"))["status"]

        assert plan("home", "above_source")["source"] == "precomputed"
        planner.publish_bins({"source": swapped}, cell)
        deadline = time.monotonic() + 10.0  # until the planner has taken the message
        while (answer := plan("home", "above_source"))["result"] == "ok":
            assert answer["source"] == "precomputed"
            assert time.monotonic() < deadline, "the planner never took the moved bin"
            time.sleep(0.1)
        assert "goal configuration" in answer["reason"], answer
        assert plan("home", "above_target")["source"] == "precomputed"
        probe.wait_for(lambda: "library motion home -> above_source reaches into the bins"
                       in nodes["planner"].output() and "bin source moved" in
                       nodes["planner"].output(), 10.0, "the planner's log of the move")
