"""Issue 6, item 3's detection: the driver stops answering mid-run (SIGSTOP on sim_bridge_node:
a hung driver; the kill and respawn are test_sim_restart.py). The task node notices within
1.5 s (its status says ``driver: silent``), sends no trajectory until joint states come back,
then plans the interrupted move again and finishes the run with every object transferred and
none lost."""

from __future__ import annotations

import json
import os
import random
import signal
import time

import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from driver_watch import DriverWatch
from graph_probe import GraphProbe
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from small_cell import start_small_cell
from std_msgs.msg import String

from cell_launcher.processes import NodeProcesses

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
SEED, OBJECTS = 3, 5
STALL_S = 3.0
DETECT_S = 1.5


@pytest.mark.timeout(900)
def test_a_silent_driver_halts_the_task_until_it_is_back(ros_context, domain_id, tmp_path,
                                                         robot_description_ok):
    got: dict = {}
    with NodeProcesses(domain_id, log_dir=str(tmp_path)) as processes:
        nodes = start_small_cell(processes, tmp_path, SEED, OBJECTS, {"mode": "async"})
        probe = GraphProbe(ros_context, "driver_loss_probe")
        watch = DriverWatch(probe.node)
        probe.node.create_subscription(String, "task/report", lambda m: got.update(
            report=json.loads(m.data)), LATCHED)
        probe.node.create_subscription(DiagnosticStatus, "sim/scene_summary", lambda m: got.update(
            summary={v.key: v.value for v in m.values}), 10)
        try:
            probe.wait_for(lambda: int(got.get("summary", {}).get("count_in_target_bin", 0)),
                           400.0, "the first object in the target bin", period_s=0.1)
            time.sleep(random.Random(SEED).uniform(0.0, 2.0))  # mid-move, most likely
            sim = nodes["sim"].popen.pid
            os.killpg(sim, signal.SIGSTOP)
            stopped_s = time.monotonic()
            try:
                probe.wait_for(lambda: watch.silent_at, 10.0, "the task node's driver loss")
                time.sleep(max(0.0, stopped_s + STALL_S - time.monotonic()))
                sent_while_silent = watch.sent_between(watch.silent_at)
            finally:
                os.killpg(sim, signal.SIGCONT)
            probe.wait_for(lambda: got.get("report"), 600.0, "the report", period_s=0.1)
            report = got["report"]
            probe.wait_for(lambda: float(got.get("summary", {}).get("sim_time_s", 0))
                           > report["end_s"], 30.0, "the scene summary after the run")
            summary = got["summary"]
        finally:
            probe.close()
    detected_s = watch.silent_at - stopped_s
    print(f"driver loss noticed {detected_s:.2f} s after the stall; losses "
          f"{report['driver_losses']}, interrupted moves {report['estop_interruptions']}")
    assert detected_s <= DETECT_S, detected_s
    assert not sent_while_silent, sent_while_silent
    assert len(report["driver_losses"]) >= 1 and report["driver_losses"][0][1] is not None
    assert not report["stop_reason"].startswith("failed"), report["stop_reason"]
    assert summary["count_lost"] == "0" and summary["count_held"] == "0", summary
    assert report["transferred"] == OBJECTS == int(summary["count_in_target_bin"]), summary
