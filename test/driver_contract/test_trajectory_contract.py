"""The driver contract, arm side (docs/interfaces.md, "Trajectory semantics" and "E-stop"):
execution on time and on target, every rejection class (the arm does not move and
/diagnostics names the class), the velocity limit at 95 % and 110 %, and the e-stop. Run against
every driver the fixture in conftest.py starts; times are the driver's (joint-state stamps)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from driving import current, execute, rejection_count, wait_until_still
from motion import move_msg
from std_msgs.msg import Bool

from cell_core.numpy_to_msg import joint_trajectory_msg, seconds_to_time
from cell_core.robot_model import joint_position_limits

LEAD_S = 1.5  # a stamped start this far ahead of the driver's clock: well after delivery
ROOM_RAD = 0.05  # a goal this far inside a joint's limits at least


def _away(arm, q0, offsets_rad) -> np.ndarray:
    """``q0`` moved by ``offsets_rad``, each joint the way it has room to go (wherever the
    driver's start pose and the tests before left the arm)."""
    limits = np.array(joint_position_limits(arm))
    offsets = np.broadcast_to(np.asarray(offsets_rad, dtype=float), q0.shape)
    ahead = q0 + offsets
    fits = (ahead >= limits[:, 0] + ROOM_RAD) & (ahead <= limits[:, 1] - ROOM_RAD)
    return np.where(fits, ahead, q0 - offsets)


@pytest.fixture
def sim(driver):
    return driver.probe, driver.process, driver.arm


def test_valid_trajectory_executes_on_time_and_on_target(sim):
    probe, _, arm = sim
    q0 = current(probe)[1]
    goal = _away(arm, q0, [0.6, -0.3, 0.4, 0.5, -0.5, 0.4, 0.8])
    commanded, measured, final = execute(probe, arm, goal, fraction=0.8, lead_s=LEAD_S)
    assert np.max(np.abs(final - goal)) < 0.01
    assert abs(measured - commanded) <= 0.05 * commanded + 0.05, (measured, commanded)


def _base(probe, arm):
    wait_until_still(probe)
    q0 = current(probe)[1]
    msg, _ = move_msg(arm, q0, _away(arm, q0, 0.2), fraction=0.5)
    return msg, q0


def _unknown(msg, arm, q0):
    msg.joint_names[2] = "elbow_of_someone_else"


def _missing(msg, arm, q0):
    msg.joint_names = msg.joint_names[:-1]
    for p in msg.points:
        p.positions, p.velocities, p.accelerations = (
            p.positions[:-1], p.velocities[:-1], p.accelerations[:-1])


def _duplicate(msg, arm, q0):
    msg.joint_names[1] = msg.joint_names[0]


def _no_points(msg, arm, q0):
    msg.points = []


def _time_not_increasing(msg, arm, q0):
    msg.points[5].time_from_start = msg.points[4].time_from_start


def _size_mismatch(msg, arm, q0):
    msg.points[3].positions = list(msg.points[3].positions) + [0.0]


def _nan(msg, arm, q0):
    positions = list(msg.points[6].positions)
    positions[3] = math.nan
    msg.points[6].positions = positions


def _inf(msg, arm, q0):
    velocities = list(msg.points[6].velocities)
    velocities[1] = math.inf
    msg.points[6].velocities = velocities


def _position_limit(msg, arm, q0):
    goal = q0.copy()
    goal[1] = 2.2  # joint 2 limit is 2.094 rad
    new, _ = move_msg(arm, q0, goal, fraction=0.5)
    msg.points = new.points


def _velocity_limit(msg, arm, q0):
    goal = q0 + np.array([0, 0, 0, 1.0, 0, 0, 0])
    new, _ = move_msg(arm, q0, goal, fraction=1.0,
                      duration_s=1.875 * 1.0 / (1.5 * arm.velocity_limits_rad_s[3]))
    msg.points = new.points


def _acceleration_limit(msg, arm, q0):
    # Points at a legal speed whose spline implies a jump: big velocity changes between points.
    t = np.array([0.0, 0.2, 0.4])
    goal = q0 + np.array([0.2, 0, 0, 0, 0, 0, 0])
    positions = np.vstack([q0, (q0 + goal) / 2, goal])
    velocities = np.zeros((3, 7))
    velocities[1, 0] = 1.4
    new = joint_trajectory_msg(arm.joint_names, t, positions, velocities)
    msg.points = new.points


def _start_far(msg, arm, q0):
    shifted = q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1])
    new, _ = move_msg(arm, shifted, shifted + 0.1, fraction=0.5)
    msg.points = new.points


def _nonzero_final_velocity(msg, arm, q0):
    velocities = list(msg.points[-1].velocities)
    velocities[0] = 0.2
    msg.points[-1].velocities = velocities


def _ends_in_past(msg, arm, q0):
    msg.header.stamp = seconds_to_time(1.0)  # sim time is well past 1 s + the duration


def _missing_velocities(msg, arm, q0):
    for p in msg.points:
        p.velocities, p.accelerations = [], []


REJECTIONS = [
    (_unknown, "unknown_joint"),
    (_missing, "missing_joint"),
    (_duplicate, "duplicate_joint"),
    (_no_points, "no_points"),
    (_time_not_increasing, "time_not_increasing"),
    (_size_mismatch, "size_mismatch"),
    (_nan, "not_finite"),
    (_inf, "not_finite"),
    (_position_limit, "position_limit"),
    (_velocity_limit, "velocity_limit"),
    (_acceleration_limit, "acceleration_limit"),
    (_start_far, "start_state_mismatch"),
    (_nonzero_final_velocity, "nonzero_final_velocity"),
    (_ends_in_past, "ends_in_past"),
    (_missing_velocities, "missing_velocities"),
]


def assert_rejected_and_still(probe, msg, reason):
    before = rejection_count(probe)
    start_time, q_before, _ = current(probe)
    probe.trajectory_pub.publish(msg)
    status = probe.wait_for(
        lambda: (s := probe.controller_status()) and int(s["rejected"]) > before and s,
        20.0, f"a rejection ({reason}) on /diagnostics")
    assert status["last_rejection_reason"] == reason, status
    assert status["last_rejection_detail"]
    probe.wait_sim_time(1.0)
    motion = [np.max(np.abs(s[1] - q_before)) for s in probe.joint_states_since(start_time)]
    assert motion and max(motion) < 1e-4, max(motion)


@pytest.mark.parametrize("mutate, reason", REJECTIONS, ids=[r[1] + "_" + r[0].__name__
                                                            for r in REJECTIONS])
def test_rejection_class(sim, mutate, reason):
    probe, _, arm = sim
    msg, q0 = _base(probe, arm)
    mutate(msg, arm, q0)
    assert_rejected_and_still(probe, msg, reason)


@pytest.mark.parametrize("joint", [0, 3, 6])
def test_velocity_limit_110_percent_rejected_95_percent_executes(sim, joint):
    probe, _, arm = sim
    limit = arm.velocity_limits_rad_s[joint]
    wait_until_still(probe)
    q0 = current(probe)[1]
    goal = q0.copy()
    delta = 1.2  # long enough that the acceleration stays well inside its limit
    goal[joint] += -delta if q0[joint] > 0.3 else delta
    too_fast, _ = move_msg(arm, q0, goal, duration_s=1.875 * delta / (1.10 * limit))
    assert_rejected_and_still(probe, too_fast, "velocity_limit")
    commanded, measured, final = execute(probe, arm, goal, lead_s=LEAD_S,
                                         duration_s=1.875 * delta / (0.95 * limit))
    assert np.max(np.abs(final - goal)) < 0.01
    assert abs(measured - commanded) <= 0.05 * commanded + 0.05


def test_estop_stops_within_half_a_second_and_never_resumes(sim):
    probe, _, arm = sim
    wait_until_still(probe)
    q0 = current(probe)[1]
    goal = _away(arm, q0, [1.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    msg, duration_s = move_msg(arm, q0, goal, fraction=0.9)
    probe.trajectory_pub.publish(msg)
    probe.wait_for(lambda: np.max(np.abs(current(probe)[2])) > 0.8 * arm.velocity_limits_rad_s[0]
                   * 0.9 * 0.5, 20.0, "the arm at speed")
    probe.estop_pub.publish(Bool(data=True))
    pressed_at = float(probe.wait_for(
        lambda: probe.controller_status().get("estop_pressed_time_s"), 10.0,
        "the e-stop to be taken"))
    probe.wait_for(lambda: probe.controller_status().get("state") == "estopped", 10.0,
                   "standstill")
    states = probe.joint_states_since(pressed_at - 0.5)
    moving = [s for s in states if np.max(np.abs(s[2])) > 1e-3]
    assert moving, "the arm was not moving when the e-stop was pressed"
    assert moving[-1][0] - pressed_at <= 0.5, moving[-1][0] - pressed_at
    stopped_q = current(probe)[1]
    assert np.max(np.abs(stopped_q - goal)) > 0.1  # it really stopped short

    retry, _ = move_msg(arm, stopped_q, _away(arm, stopped_q, 0.1), fraction=0.5)
    assert_rejected_and_still(probe, retry, "estop_active")

    release_time = probe.clock_s
    probe.estop_pub.publish(Bool(data=False))
    probe.wait_for(lambda: probe.controller_status().get("state") == "holding", 10.0,
                   "the release")
    probe.wait_sim_time(1.5)
    drift = [np.max(np.abs(s[1] - stopped_q)) for s in probe.joint_states_since(release_time)]
    assert max(drift) < 1e-3, "the old trajectory resumed after release"
