"""The whole graph over DDS: sim_bridge_node, planner_node, perception_node and task_node as
separate processes on a small scene, as fast as possible; ground truth (the simulator's scene
summary) checks what the task node reports."""

from __future__ import annotations

import json
import threading

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from graph_probe import GraphProbe
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from cell_launcher.processes import NodeProcesses

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
SEED, OBJECTS = 3, 5  # a cube, a soap bar, a tea box, a jar and a can (the can lies down)


@pytest.mark.timeout(900)
@pytest.mark.parametrize("mode", ["async", "sequential"])
def test_small_scene_end_to_end(ros_context, domain_id, tmp_path, robot_description_ok, mode):
    with NodeProcesses(domain_id, log_dir=str(tmp_path)) as processes:
        nodes = {
            # Bins where the scene put them (randomized); the planner plans where perception
            # sees them.
            "sim": processes.start_node("sim_bridge_node", parameters={
                "seed": SEED, "object_count": OBJECTS, "real_time_factor": 0.0}),
            "planner": processes.start_node("planner_node", parameters={
                "library_grid_points": 1, "rrt_star_budget_s": 0.5,
                "cache_dir": str(tmp_path / "cache"), "bins_from_perception": True}),
            "perception": processes.start_node("perception_node"),
            "task": processes.start_node("task_node", parameters={
                "mode": mode, "time_limit_s": 200.0}),
        }
        probe = GraphProbe(ros_context, "end_to_end_probe")
        got: dict = {}
        lock = threading.Lock()

        def keep(key, value):
            with lock:
                got[key] = value
        probe.node.create_subscription(String, "task/report",
                                       lambda m: keep("report", json.loads(m.data)), LATCHED)
        probe.node.create_subscription(
            DiagnosticStatus, "sim/scene_summary",
            lambda m: keep("summary", {v.key: v.value for v in m.values}), 10)
        try:
            try:
                probe.wait_for(lambda: "report" in got, 400.0, "the task node's report")
            except TimeoutError as error:
                logs = "\n".join(f"--- {n}:\n{p.output()[-2500:]}" for n, p in nodes.items())
                raise AssertionError(f"{error}\n{logs}") from error
            report = got["report"]
            end_s = report["end_s"]
            probe.wait_for(lambda: float(got.get("summary", {}).get("sim_time_s", 0)) > end_s,
                           30.0, "the scene summary after the run")
            summary = got["summary"]
        finally:
            probe.close()
    for name, process in nodes.items():
        assert not process.alive(), f"{name} still running"
    assert not report["stop_reason"].startswith("failed"), report["stop_reason"]
    assert summary["count_lost"] == "0" and summary["count_held"] == "0", summary
    # What the task node believes it transferred is what the simulator has in the target bin.
    assert int(summary["count_in_target_bin"]) == report["transferred"], (summary, report)
    # Every object reached the target bin (the lying can included).
    assert report["transferred"] == OBJECTS, (summary, report["stop_reason"])
    assert report["mode"] == mode
