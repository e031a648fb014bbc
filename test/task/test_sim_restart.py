"""Issue 6, item 3: sim_bridge_node killed with SIGKILL mid-move, or its sim loop stalled
mid-move (``fault_stall_s``: as a write blocked for good in the middleware, after which its
stall watchdog ends the process with status 1). The launcher's supervisor respawns it, and
with ``state_file`` it resumes the world it saved (sim_bridge_node/world_state.py) as a real
driver's cell would be found: objects where they lay, the arm where it stood, suction off. The
task node notices within 1.5 s, sends nothing until joint states are back, plans the
interrupted move again and finishes the run. An object held at the crash falls when the
suction goes off; the report's picks say what became of it (dropped, then re-picked), and the
scene summary where it ended."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from driver_watch import DriverWatch
from graph_probe import GraphProbe
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from cell_core.node_graph import NodeLaunch
from cell_launcher.processes import NodeProcesses
from cell_launcher.supervisor import Supervisor

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
SEED, OBJECTS = 4, 6
STALL_EXIT_S = 3.0  # the simulator's stall watchdog where it is stalled [s, wall]
DETECT_S = 1.5
MID_MOVE_S = 0.3  # after a trajectory is sent: the arm is moving


def _stall(probe, seconds: float) -> None:
    """Set the running simulator's fault_stall_s (what ``ros2 param set`` does)."""
    request = SetParameters.Request(parameters=[Parameter(
        name="fault_stall_s", value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                   double_value=seconds))])
    client = probe.node.create_client(SetParameters, "/sim_bridge_node/set_parameters")
    result = probe.call(client, request, timeout_s=10.0)
    assert result.results[0].successful, result.results[0].reason


@pytest.mark.timeout(900)
@pytest.mark.parametrize("how", ["killed", "stalled"])
def test_killed_or_stalled_simulator_is_respawned_resumes_its_world_and_the_run_finishes(
        ros_context, domain_id, tmp_path, robot_description_ok, how):
    state_file = str(tmp_path / "sim_state.json")
    got: dict = {}
    lock = threading.Lock()
    with NodeProcesses(domain_id, log_dir=str(tmp_path)) as processes:
        nodes = {
            "sim_bridge_node": processes.start_node("sim_bridge_node", parameters={
                "seed": SEED, "object_count": OBJECTS, "real_time_factor": 1.0,
                "state_file": state_file,
                # killed: the default watchdog (20 s), which must not fire in this run
                **({"stall_exit_s": STALL_EXIT_S} if how == "stalled" else {})}),
            "planner_node": processes.start_node("planner_node", parameters={
                "library_grid_points": 1, "rrt_star_budget_s": 0.5,
                "cache_dir": str(tmp_path / "cache"), "bins_from_perception": True}),
            "perception_node": processes.start_node("perception_node"),
            "task_node": processes.start_node("task_node", parameters={"mode": "async"}),
        }
        launches = [NodeLaunch("sim_bridge_node", (), respawn=True, respawn_delay_s=1.0,
                               respawn_max_retries=1)] + [
            NodeLaunch(name, ()) for name in nodes if name != "sim_bridge_node"]
        supervisor = Supervisor(processes, nodes, launches)
        probe = GraphProbe(ros_context, "sim_restart_probe")

        watch = DriverWatch(probe.node)

        def on_summary(msg):
            values = {v.key: v.value for v in msg.values}
            with lock:
                got["summary"] = values
                got.setdefault("held_at", {})
                if got.get("killed_s") is None:
                    got["held_at"] = {k: v for k, v in values.items()
                                      if k.startswith("object_") and v.endswith(" held")}
        probe.node.create_subscription(String, "task/report", lambda m: got.update(
            report=json.loads(m.data)), LATCHED)
        probe.node.create_subscription(DiagnosticStatus, "sim/scene_summary", on_summary, 10)

        def step():
            failed = supervisor.check()
            assert not failed, "\n".join(f"--- {n}:\n{nodes[n].output()[-3000:]}"
                                         for n in failed)
        try:
            probe.wait_for(lambda: step() or int(got.get("summary", {}).get(
                "count_in_target_bin", 0)), 400.0, "the first object in the target bin",
                period_s=0.1)
            sent_before = watch.sent()
            probe.wait_for(lambda: watch.sent() > sent_before, 60.0, "a trajectory sent")
            time.sleep(MID_MOVE_S)
            with lock:
                got["killed_s"] = time.monotonic()
                last_joint_s = probe.clock_s
                held = dict(got["held_at"])
            first_sim = nodes["sim_bridge_node"]  # supervisor.running: the respawned one later
            if how == "killed":
                os.killpg(first_sim.popen.pid, signal.SIGKILL)
            else:
                _stall(probe, 10 * STALL_EXIT_S)
                with lock:
                    got["killed_s"] = time.monotonic()  # the stall begins at the loop's next turn
            killed_s = got["killed_s"]
            probe.wait_for(lambda: watch.silent_at, 10.0, "the task node's driver loss")
            probe.wait_for(lambda: step() or supervisor.respawns["sim_bridge_node"] == 1, 30.0,
                           "the simulator respawned", period_s=0.05)
            # Back as the task node hears it (this probe may discover the new process later).
            probe.wait_for(lambda: step() or watch.back_at, 120.0,
                           "the task node hearing the respawned simulator", period_s=0.05)
            back_s = watch.back_at
            sent_while_down = watch.sent_between(watch.silent_at, back_s)
            probe.wait_for(lambda: step() or probe.clock_s > last_joint_s, 60.0,
                           "joint states from the respawned simulator", period_s=0.05)
            probe.wait_for(lambda: step() or got.get("report"), 600.0, "the report",
                           period_s=0.1)
            report = got["report"]
            probe.wait_for(lambda: float(got.get("summary", {}).get("sim_time_s", 0))
                           > report["end_s"], 30.0, "the scene summary after the run")
            summary = got["summary"]
            sim_log = supervisor.running["sim_bridge_node"].output()
            first_sim_log = first_sim.output()
        finally:
            probe.close()
    detected_s = watch.silent_at - killed_s
    context = (f"stop reason {report['stop_reason']!r}; held at the kill {held}; summary "
               f"{summary}\n--- sim log:\n{sim_log[-3000:]}")
    print(f"simulator {how}: noticed {detected_s:.2f} s later, back {back_s - killed_s:.1f} s "
          f"later; driver losses {report['driver_losses']}; held at the kill {held}; "
          f"picks {[p['result'] for p in report['picks']]}")
    assert detected_s <= DETECT_S, detected_s
    if how == "stalled":  # ended by its watchdog, which said where the loop stood
        assert first_sim.popen.returncode == 1, (supervisor.events, first_sim_log[-3000:])
        assert "the sim loop not progressing for" in first_sim_log, first_sim_log[-3000:]
        assert "Timeout" in first_sim_log and "_stall" in first_sim_log, first_sim_log[-3000:]
    assert not sent_while_down, sent_while_down
    assert "resumed the world saved at sim time" in sim_log, sim_log[-3000:]
    assert report["driver_losses"] and report["driver_losses"][0][1] is not None, report
    assert not report["stop_reason"].startswith("failed"), context
    assert summary["count_held"] == "0", context
    # Every object ends in the target bin; only one held at the crash may be lost, and the
    # report then shows the drop.
    outside = {k: v for k, v in summary.items()
               if k.startswith("object_") and not v.endswith(" in_target_bin")}
    assert set(outside) <= set(held), (outside, context)
    if outside:
        assert any(p["result"] == "dropped" for p in report["picks"]), context
