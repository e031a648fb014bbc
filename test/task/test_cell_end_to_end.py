"""The whole graph over DDS: sim_bridge_node, planner_node, perception_node and task_node as
separate processes on a small scene, as fast as possible; ground truth (the simulator's scene
summary) checks what the task node reports."""

from __future__ import annotations

import json
import threading
import time

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from graph_probe import GraphProbe
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from small_cell import start_small_cell
from std_msgs.msg import String

from cell_launcher.demo import ObjectEvents, overlapped_fraction
from cell_launcher.processes import NodeProcesses

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
CELL_TOPICS = {"/joint_states", "/arm_controller/joint_trajectory", "/gripper/vacuum",
               "/task/status", "/perception/picks", "/planner/trajectory",
               "/source_camera/color/image_raw"}
SEED, OBJECTS = 3, 5  # a cube, a soap bar, a tea box, a jar and a can (the can lies down)


def topics_seen_from_another_domain(domain_id: int, watch_s: float = 3.0) -> set:
    import rclpy
    from rclpy.context import Context

    other = domain_id + 1 if domain_id < 100 else domain_id - 1
    context = Context()
    rclpy.init(context=context, domain_id=other)
    try:
        node = rclpy.create_node("other_domain_probe", context=context)
        seen: set = set()
        deadline = time.monotonic() + watch_s
        while time.monotonic() < deadline:
            seen |= {name for name, _ in node.get_topic_names_and_types()}
            time.sleep(0.2)
        node.destroy_node()
        return seen
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.timeout(900)
@pytest.mark.parametrize("mode", ["async", "sequential"])
def test_small_scene_end_to_end(ros_context, domain_id, tmp_path, robot_description_ok, mode):
    with NodeProcesses(domain_id, log_dir=str(tmp_path)) as processes:
        nodes = start_small_cell(processes, tmp_path, SEED, OBJECTS,
                                 {"mode": mode, "time_limit_s": 200.0})
        probe = GraphProbe(ros_context, "end_to_end_probe")
        got: dict = {}
        lock = threading.Lock()

        def keep(key, value):
            with lock:
                got[key] = value
        probe.node.create_subscription(String, "task/report",
                                       lambda m: keep("report", json.loads(m.data)), LATCHED)
        places = ObjectEvents()  # where each object went

        def on_summary(msg):
            values = {v.key: v.value for v in msg.values}
            keep("summary", values)
            with lock:
                places.update(values)
        probe.node.create_subscription(DiagnosticStatus, "sim/scene_summary", on_summary, 10)
        try:
            try:
                probe.wait_for(lambda: "report" in got, 400.0, "the task node's report")
            except TimeoutError as error:
                logs = "\n".join(f"--- {n}:\n{p.output()[-2500:]}" for n, p in nodes.items())
                raise AssertionError(f"{error}\n{logs}") from error
            report = got["report"]
            # Every node still up: no publisher/subscription pair of the cell mismatches QoS,
            # and a node in another domain sees none of its topics.
            incompatible = probe.incompatible_qos()
            foreign = topics_seen_from_another_domain(domain_id)
            end_s = report["end_s"]
            probe.wait_for(lambda: float(got.get("summary", {}).get("sim_time_s", 0)) > end_s,
                           30.0, "the scene summary after the run")
            summary = got["summary"]
            with lock:
                paths = places.paths()
        finally:
            probe.close()
    for name, process in nodes.items():
        assert not process.alive(), f"{name} still running"
    assert not incompatible, incompatible
    assert not foreign & CELL_TOPICS, foreign
    assert not report["stop_reason"].startswith("failed"), report["stop_reason"]
    # Where a lost object fell (the simulator says), and how each pick ended (the task says).
    sim_log = nodes["sim"].output().splitlines()
    falls = [line for line in sim_log if " left in_" in line]
    outcomes = [(p["object_name"], p["result"], p["placement"], p["ended_s"])
                for p in report["picks"]]
    assert summary["count_held"] == "0", (summary, falls, outcomes)
    # Every object reached the target bin (the lying can included), and none was lost on the
    # way there: from the source bin, the cup or in transit.
    assert len(paths) == OBJECTS, paths
    assert all(p[0] == "in_source_bin" for p in paths.values()), paths
    never_placed = {o: p for o, p in paths.items() if "in_target_bin" not in p}
    assert not never_placed, (never_placed, falls, outcomes)
    assert report["transferred"] == OBJECTS, (summary, report["stop_reason"])
    # One that left the target bin after it came to rest there fell off the pile (placement
    # physics: issue 5's "0 lost", measured by ./cell bench cell). Counted and printed here;
    # what the task node reports it transferred is what reached the target bin.
    fell_off_pile = [o for o, p in paths.items() if p[-1] != "in_target_bin"]
    assert int(summary["count_in_target_bin"]) == OBJECTS - len(fell_off_pile), summary
    # The overlap the modes differ by: async senses and plans while the arm moves; the
    # sense-plan-move baseline makes every look and plan with the arm standing.
    overlapped = overlapped_fraction(report)
    print(f"{mode}: {len(fell_off_pile)} fell off the target pile afterwards: {falls}; "
          f"sensing and planning overlapped with motion: {overlapped:.3f}")
    assert report["mode"] == mode
    if mode == "async":
        assert overlapped > 0.3, overlapped
    else:
        assert overlapped < 0.02, overlapped
