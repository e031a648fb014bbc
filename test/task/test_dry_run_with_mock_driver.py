"""A motion-only dry run: planner_node, perception_node and task_node against mock_driver_node
(no physics) whose cameras replay frames recorded from the simulator moments before.

The replayed bin never empties and the vacuum mirrors the suction command, so the task node runs
pick cycles until its time limit; what is checked is that the cycle runs end to end on a second
driver: every phase, every trajectory accepted (a perfect-tracking driver must never have to
refuse one), and the task's report agreeing with what the driver executed.
"""

from __future__ import annotations

import json
import threading

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from graph_probe import GraphProbe
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from cell_launcher.processes import NodeProcesses, recorder_command, stop_process

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
TIME_LIMIT_S = 45.0  # of the mock's time (wall time)


def _record_frames(ros_context, domain_id, directory) -> str:
    path = str(directory / "frames.mcap")
    with NodeProcesses(domain_id, log_dir=str(directory)) as processes:
        recorder = processes.start("cell_recorder", recorder_command(path, 1000.0))
        sim = processes.start_node("sim_bridge_node", parameters={
            "seed": 3, "object_count": 5, "real_time_factor": 1.0})
        probe = GraphProbe(ros_context, "frame_recording_probe")
        try:
            for camera in ("source_camera", "target_camera"):
                probe.subscribe_camera(camera)
            probe.wait_for(lambda: probe.get("source_camera/depth") and probe.get(
                "target_camera/depth"), 90.0, "frames from both cameras")
            # The recorder finds topics on a 0.5 s timer, after its own start: on a loaded
            # machine (a CI suite) it had not subscribed to the cameras within the 2 s below,
            # the recording held no complete frame, and the mock refused it. Subscribed when
            # it and this probe are both counted.
            topics = [f"/{camera}/{topic}" for camera in ("source_camera", "target_camera")
                      for topic in ("color/image_raw", "aligned_depth_to_color/image_raw",
                                    "color/camera_info")]
            probe.wait_for(lambda: all(probe.node.count_subscribers(t) >= 2 for t in topics),
                           60.0, "the recorder's subscriptions to every camera topic")
            probe.wait_sim_time(2.0)  # a few frames each
        except TimeoutError as error:
            raise AssertionError(f"{error}\n{sim.output()[-2000:]}\n"
                                 f"{recorder.output()[-2000:]}") from error
        finally:
            probe.close()
        assert stop_process(recorder) == 0, recorder.output()[-2000:]
    return path


@pytest.mark.timeout(600)
def test_pick_cycles_run_motion_only_on_the_mock_driver(ros_context, domain_id, tmp_path,
                                                        robot_description_ok):
    frames = _record_frames(ros_context, domain_id, tmp_path)
    with NodeProcesses(domain_id, log_dir=str(tmp_path)) as processes:
        nodes = {
            "mock": processes.start_node("mock_driver_node", parameters={"frames_mcap": frames}),
            "planner": processes.start_node("planner_node", parameters={
                "library_grid_points": 1, "rrt_star_budget_s": 0.5,
                "cache_dir": str(tmp_path / "cache"), "bins_from_perception": True}),
            "perception": processes.start_node("perception_node"),
            "task": processes.start_node("task_node", parameters={"time_limit_s": TIME_LIMIT_S}),
        }
        probe = GraphProbe(ros_context, "dry_run_probe")
        got: dict = {}
        lock = threading.Lock()

        def on_diagnostics(msg):
            for status in msg.status:
                if status.name == "mock_driver_node: arm_controller":
                    with lock:
                        got["controller"] = {v.key: v.value for v in status.values}
        probe.node.create_subscription(String, "task/report", lambda m: got.update(
            report=json.loads(m.data)), LATCHED)
        probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 10)
        try:
            try:
                probe.wait_for(lambda: "report" in got, 300.0, "the task node's report")
                probe.wait_sim_time(1.5)  # the driver's next diagnostics
            except TimeoutError as error:
                logs = "\n".join(f"--- {n}:\n{p.output()[-2000:]}" for n, p in nodes.items())
                raise AssertionError(f"{error}\n{logs}") from error
        finally:
            probe.close()
    report, controller = got["report"], got["controller"]
    (tmp_path / "report.json").write_text(json.dumps(report, indent=1))  # kept for a failure
    assert report["stop_reason"].startswith("scene time limit"), report["stop_reason"]
    done = [p for p in report["picks"] if p["result"] == "transferred"]
    assert done, [p["result"] for p in report["picks"]]
    phases = {name for name, *_ in done[0]["phases"]}
    assert {"descend", "grasp", "lift", "transfer", "place"} <= phases, phases
    labels = {label for *_, label in report["motion"]}
    assert {"to source", "descend", "lift", "transfer", "place", "raise"} <= labels, labels
    # After each release, back over the source bin, or straight to the next pick from over
    # the target slot (an approach: its descend starts there).
    approached = [p for p in done[1:] if p["descend_from"].startswith("above_target")]
    assert "return" in labels or approached, [(p["descend_from"], p["result"]) for p in done]
    # Every motion the task sent was a valid trajectory for the driver, and it ran them all.
    assert controller["rejected"] == "0", controller
    assert int(controller["accepted"]) == len(report["motion"]), (controller, report["motion"])
