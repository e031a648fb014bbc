"""The e-stop in the middle of a run (issue 6): pressed during 20 moves, each time the arm is at
standstill within 0.5 s and does not move until the release; after each release the task node
plans the rest of the interrupted move from where the arm stopped (the driver never resumes the
old one), and the run still transfers every object with none lost."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from graph_probe import GraphProbe
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from small_cell import start_small_cell
from std_msgs.msg import Bool, String

from cell_launcher.processes import NodeProcesses

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
SEED, OBJECTS = 3, 5
PRESSES = 20
HOLD_S = 0.5  # sim time the e-stop stays pressed
STANDSTILL_S = 0.5
MOVING_RAD_S = 0.2
# The simulator's joint speed read at standstill: about 3e-5 rad/s, and up to 5.1e-3 rad/s in
# these runs with the arm stopped low in the source bin, where the cup may rest on an object
# that pushes back (once 0.0075 rad off its setpoint): the hold is a servo, not a brake.
STILL_RAD_S = 1e-2


def _press_during_moves(probe, got, presses):
    """Press the e-stop while the arm moves, PRESSES times (or until the run ends)."""
    def moving():
        state = probe.last_joint_state()
        return "report" in got or (state is not None and np.max(np.abs(state[2])) > MOVING_RAD_S)
    while len(presses) < PRESSES and "report" not in got:
        try:
            probe.wait_for(moving, 120.0, "the arm moving", period_s=0.005)
        except TimeoutError:
            return
        if "report" in got:
            return
        pressed_s = probe.clock_s
        probe.estop_pub.publish(Bool(data=True))
        probe.wait_sim_time(HOLD_S)
        released_s = probe.clock_s
        probe.estop_pub.publish(Bool(data=False))
        presses.append((pressed_s, released_s))
        probe.wait_sim_time(0.3)


@pytest.mark.timeout(900)
def test_twenty_estops_during_a_run_lose_nothing(ros_context, domain_id, tmp_path,
                                                  robot_description_ok):
    with NodeProcesses(domain_id, log_dir=str(tmp_path)) as processes:
        # Real time: the standstill deadline is the driver's, judged in its own time as on a
        # robot. As fast as possible, a press that DDS delivered 0.1 s late on a loaded
        # machine was 0.3 s of sim time late, and the arm still moved 0.5 s after it.
        nodes = start_small_cell(processes, tmp_path, SEED, OBJECTS, {"time_limit_s": 400.0},
                                 real_time_factor=1.0)
        probe = GraphProbe(ros_context, "estop_probe")
        got: dict = {}
        probe.node.create_subscription(String, "task/report", lambda m: got.update(
            report=json.loads(m.data)), LATCHED)
        probe.node.create_subscription(DiagnosticStatus, "sim/scene_summary", lambda m: got.update(
            summary={v.key: v.value for v in m.values}), 10)
        presses: list = []
        presser = threading.Thread(target=_press_during_moves, args=(probe, got, presses),
                                   daemon=True)
        presser.start()
        try:
            try:
                probe.wait_for(lambda: "report" in got, 600.0, "the task node's report")
                probe.wait_for(lambda: float(got.get("summary", {}).get("sim_time_s", 0))
                               > got["report"]["end_s"], 30.0, "the scene summary after it")
            except TimeoutError as error:
                logs = "\n".join(f"--- {n}:\n{p.output()[-2500:]}" for n, p in nodes.items())
                raise AssertionError(f"{error}\n{logs}") from error
            presser.join(timeout=10.0)
            states = probe.joint_states_since(0.0)
        finally:
            probe.close()
    report, summary = got["report"], got["summary"]
    assert len(presses) == PRESSES, f"only {len(presses)} presses before the run ended"
    for pressed_s, released_s in presses:
        during = [s for s in states if pressed_s <= s[0] <= released_s]
        assert during, (pressed_s, released_s)
        still = [s for s in during if s[0] >= pressed_s + STANDSTILL_S]
        assert still, "the press was shorter than the standstill deadline"
        # At standstill by 0.5 s after the press, and not moving until the release.
        spread = np.max(np.abs(np.array([s[1] for s in still]) - still[0][1]))
        assert spread < 1e-3, (pressed_s, spread)
        assert max(float(np.max(np.abs(s[2]))) for s in still) < STILL_RAD_S, pressed_s
    assert report["estop_presses"] == PRESSES, report["estop_presses"]
    assert report["estop_interruptions"] >= PRESSES // 2, report["estop_interruptions"]
    assert not report["stop_reason"].startswith("failed"), report["stop_reason"]
    assert summary["count_lost"] == "0", summary
    assert report["transferred"] == OBJECTS == int(summary["count_in_target_bin"]), (
        report["stop_reason"], summary)
