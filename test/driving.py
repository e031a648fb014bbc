"""Driving the arm over DDS in tests: wait for rest, execute a move and time it."""

from __future__ import annotations

import numpy as np
from motion import move_msg

from cell_core.numpy_to_msg import seconds_to_time

SETTLE_TOLERANCE_RAD = 0.01


def current(probe):
    return probe.last_joint_state()


def wait_until_still(probe, timeout_s=30.0):
    def still():
        state = probe.last_joint_state()
        return state is not None and np.max(np.abs(state[2])) < 1e-3
    probe.wait_for(still, timeout_s, "the arm at rest")


def rejection_count(probe) -> int:
    return int(probe.controller_status().get("rejected", "0"))


def execute(probe, arm, goal, fraction=0.5, duration_s=None, lead_s=8.0):
    """Send a min-jerk move to ``goal`` stamped to start ``lead_s`` of sim time from now (the sim
    runs ~10x real time here, so that is well after delivery), so its start is known exactly;
    return (commanded duration, measured duration, final positions).
    Measured: from the stamp until the arm is at rest within 0.01 rad of the goal."""
    wait_until_still(probe)
    _, q0, _ = current(probe)
    msg, duration_s = move_msg(arm, q0, goal, fraction, duration_s)
    start_s = probe.clock_s + lead_s
    msg.header.stamp = seconds_to_time(start_s)
    probe.trajectory_pub.publish(msg)

    def on_goal(state) -> bool:
        return (state[0] > start_s and np.max(np.abs(state[1] - goal)) < SETTLE_TOLERANCE_RAD
                and np.max(np.abs(state[2])) < 1e-3)

    try:
        probe.wait_for(lambda: on_goal(probe.last_joint_state()), 60.0, "arrival at the goal")
    except TimeoutError as error:
        raise AssertionError(f"{error}; controller: {probe.controller_status()}") from error
    # The poll above sees the latest state only (10 ms of wall time is ~0.1 s of sim time when
    # running as fast as possible): time the arrival from the full joint-state history instead.
    arrival = next(s for s in probe.joint_states_since(start_s) if on_goal(s))
    moved = [s for s in probe.joint_states_since(start_s - 1.0)
             if np.max(np.abs(s[1] - q0)) > 2e-3]
    assert moved and moved[0][0] >= start_s - 0.01, "the arm moved before its stamped start"
    wait_until_still(probe)
    return duration_s, arrival[0] - start_s, current(probe)[1]
