"""Issue 6, fuzzing the running nodes over DDS with hypothesis-made messages: sim_bridge_node's
suction service and trajectory topic, perception_node's camera topics. The nodes are real
processes; each must stay up and keep answering, and the arm's joint states never leave the
joint limits. (test_fuzz_interfaces.py fuzzes the same handling in-process, 10000 cases each.)

CELL_FUZZ_DDS_CASES (default 10000) sets the suction cases (bursts of 1-4 calls sent back to
back, every answer awaited) and the trajectories sent; the camera frames, each with a detection
request that must be answered (an error by its 1 s timeout for a frame that never pairs), are a
twentieth of it.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
from graph_probe import GraphProbe
from hypothesis import given, settings
from hypothesis import strategies as st
from perception_probe import PerceptionProbe
from std_srvs.srv import SetBool
from test_fuzz_interfaces import FUZZ, camera_frames, real_frame, trajectories

from cell_core.arm_controller import joint_limits_for
from cell_core.numpy_to_msg import (
    camera_info_msg,
    image_msg,
    seconds_to_time,
)
from cell_launcher.processes import NodeProcesses

CASES = int(os.environ.get("CELL_FUZZ_DDS_CASES", "10000"))
CALL_DEADLINE_S = 5.0
DETECT_DEADLINE_S = 10.0
FRAME_PERIOD_S = 0.01  # between fuzzed frames (the real cameras send one in 33 ms)
IN_FLIGHT = 8  # detection requests left unanswered at most
REQUEST_TIMEOUT_S = 1.0  # perception's: a request no frame answers gets its error sooner
__all__ = ["real_frame"]  # the fixture, shared with the in-process fuzzing


def _limits_kept(probe, limits, since_s: float) -> None:
    states = probe.joint_states_since(since_s)
    assert states, "no joint states while fuzzing"
    positions = np.array([s[1] for s in states])
    slack = 1e-6
    outside = (positions < limits.lower_rad - slack) | (positions > limits.upper_rad + slack)
    assert not outside.any(), positions[outside.any(axis=1)][:3]


# 10000 suction cases, 10000 trajectories and 500 frames over DDS: the suite's 300 s, a guard
# against hangs, was passed on a day the machine ran at half speed (2026-12-19); the cases are
# what the test is about, so the guard is wider here.
@pytest.mark.timeout(900)
def test_running_nodes_survive_malformed_messages(ros_context, domain_id, tmp_path, cell,
                                                  real_frame, robot_description_ok):
    limits = joint_limits_for(cell)
    with NodeProcesses(domain_id, log_dir=str(tmp_path)) as processes:
        sim = processes.start_node("sim_bridge_node", parameters={
            "real_time_factor": 1.0, "cameras_enabled": False})
        perception = processes.start_node("perception_node", parameters={
            "publish_annotated": False, "request_timeout_s": REQUEST_TIMEOUT_S})
        probe = GraphProbe(ros_context, "fuzz_probe")
        cameras = PerceptionProbe(probe)
        try:
            probe.wait_for_graph(timeout_s=60.0)
            probe.wait_for_trajectory_path()
            cameras.wait_ready()
            started_s = probe.clock_s
            phase_s = {}
            answered = {"suction": 0, "trajectories": 0, "frames": 0}

            # The suction service: every call answered, whatever the sequence.
            assert probe.suction_client.wait_for_service(timeout_sec=30.0)

            @settings(FUZZ, max_examples=CASES)
            @given(st.lists(st.booleans(), min_size=1, max_size=3), st.floats(0.0, 0.002))
            def suction(burst, pause_s):  # calls back to back, then every answer awaited
                time.sleep(pause_s)
                futures = [probe.suction_client.call_async(SetBool.Request(data=on))
                           for on in burst]
                probe.wait_for(lambda: all(f.done() for f in futures), CALL_DEADLINE_S,
                               "the suction service's answers", period_s=0.0005)
                for future in futures:
                    assert future.result().success, future.result().message
                answered["suction"] += 1

            began = time.monotonic()
            suction()
            phase_s["suction"] = time.monotonic() - began

            # The trajectory topic, from where the arm stands.
            home = probe.last_joint_state()[1]

            @settings(FUZZ, max_examples=CASES)
            @given(trajectories(list(limits.joint_names), home))
            def trajectory(msg):
                probe.trajectory_pub.publish(msg)
                answered["trajectories"] += 1
                if answered["trajectories"] % 200 == 0:
                    assert sim.alive(), sim.output()[-3000:]

            began = time.monotonic()
            trajectory()
            phase_s["trajectories"] = time.monotonic() - began
            probe.wait_sim_time(3.0)  # what was accepted last has run out
            assert sim.alive(), sim.output()[-3000:]
            _limits_kept(probe, limits, started_s)

            # The camera topics: each frame with a request; every request must be answered
            # (an error for a bad frame, by the request's timeout at the latest).
            stamp = [probe.clock_s + 1000.0]
            keys = []

            @settings(FUZZ, max_examples=max(1, CASES // 20))
            @given(camera_frames(real_frame))
            def frame(messages):
                info, color, depth = messages
                stamp[0] += 1.0
                for msg in (info, color, depth):
                    msg.header.stamp = seconds_to_time(stamp[0])
                cameras.info_pub.publish(info)
                cameras.color_pub.publish(color)
                cameras.depth_pub.publish(depth)
                keys.append(cameras.request(stamp[0]))
                time.sleep(FRAME_PERIOD_S)
                # At most IN_FLIGHT requests unanswered: the status topic keeps the last 10,
                # so a burst of expiries could overwrite answers before the probe reads them.
                if len(keys) > IN_FLIGHT:
                    _answered(keys[-IN_FLIGHT - 1])

            began = time.monotonic()
            def _answered(key):
                status = cameras.status(key, DETECT_DEADLINE_S + 5.0)
                assert status["result"] in ("ok", "empty", "nothing_pickable", "error"), status

            frame()
            for key in keys:
                _answered(key)
                answered["frames"] += 1
            phase_s["frames"] = time.monotonic() - began
            assert perception.alive(), perception.output()[-3000:]
            # Still working after it all: a good frame gets its detection.
            rgb, depth_m, k = real_frame
            stamp[0] += 1.0
            optical = cell.cameras["source_camera"].optical_frame
            cameras.info_pub.publish(camera_info_msg(stamp[0], optical, depth_m.shape[1],
                                                     depth_m.shape[0], k))
            cameras.color_pub.publish(image_msg(stamp[0], optical, rgb, "rgb8"))
            cameras.depth_pub.publish(image_msg(
                stamp[0], optical, np.round(depth_m * 1000).astype(np.uint16), "16UC1"))
            status = cameras.status(cameras.request(stamp[0]), DETECT_DEADLINE_S + 5.0)
            assert status["result"] == "ok", status
            print(f"fuzzed over DDS: {answered} in {phase_s} s")
            assert answered["suction"] == CASES and answered["trajectories"] == CASES
            assert sim.alive() and perception.alive()
        finally:
            probe.close()
