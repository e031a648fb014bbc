"""./cell bench sim: achieved real-time factor of sim_bridge_node running as fast as possible.

Starts the real node (20 objects, both cameras streaming at their described rate, the worst
case: the cell's default streams at 1 Hz and renders what perception asks for; depth noise on,
the arm executing a back-and-forth move so the controller and suction loop are busy), watches it
over DDS for --seconds of wall time, and reports sim seconds per wall second (from joint-state
stamps) and each camera's achieved rate in sim time. Lockstep: running as fast as possible, the sim
waits for a due frame, so cameras keep their sim-time rate and the factor includes rendering.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import sys
import tempfile
import time

import numpy as np


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="./cell bench sim", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="wall time measured [s]")
    parser.add_argument("--objects", type=int, default=20)
    parser.add_argument("--json", help="write the figures to this file")
    args = parser.parse_args(argv)
    from cell_launcher.processes import interrupt_on_termination

    interrupt_on_termination()  # SIGTERM too stops the nodes this starts

    domain_id = random.SystemRandom().randint(1, 101)  # 0-101: clear of ephemeral ports
    os.environ["ROS_DOMAIN_ID"] = str(domain_id)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    import rclpy
    from rclpy.context import Context
    from sensor_msgs.msg import CameraInfo

    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "test"))
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "test", "sim_bridge"))
    from graph_probe import GraphProbe
    from motion import move_msg

    from cell_core.description import load_cell_description
    from cell_core.msg_to_numpy import time_to_seconds
    from cell_launcher.processes import NodeProcesses

    cell = load_cell_description()
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    stamps = {name: [] for name in cell.cameras}
    log_dir = tempfile.mkdtemp(prefix="bench_sim_")
    with NodeProcesses(domain_id, log_dir=log_dir) as processes:
        processes.start_node("sim_bridge_node", parameters={
            "real_time_factor": 0.0, "object_count": args.objects, "seed": 1,
            "camera_rate_hz": 0.0})
        probe = GraphProbe(context, "bench_sim_probe")
        try:
            probe.wait_for_graph(120.0)
            for name in cell.cameras:
                probe.node.create_subscription(
                    CameraInfo, f"{name}/color/camera_info",  # stamped like the images
                    lambda m, n=name: stamps[n].append(time_to_seconds(m.header.stamp)), 5)
            home = np.array(cell.arm.home_positions_rad)
            away = home + np.array([0.8, 0.0, 0.0, 0.3, 0.0, -0.3, 0.0])
            wall0, sim0 = time.monotonic(), probe.clock_s
            target, next_send = away, 0.0
            while time.monotonic() - wall0 < args.seconds:
                state = probe.last_joint_state()
                if state[0] >= next_send and np.max(np.abs(state[2])) < 1e-3:
                    msg, duration_s = move_msg(cell.arm, state[1], target, fraction=0.9)
                    probe.trajectory_pub.publish(msg)
                    next_send = state[0] + duration_s + 0.2
                    target = home if target is away else away
                time.sleep(0.02)
            wall1, sim1 = time.monotonic(), probe.clock_s
            diagnostics = {v.key: v.value for s in probe.diagnostics[-1].status for v in s.values}
        finally:
            probe.close()
    rclpy.try_shutdown(context=context)

    rates = {}
    for name, values in stamps.items():
        values = [v for v in values if sim0 <= v <= sim1]
        rates[name] = (len(values) - 1) / (values[-1] - values[0]) if len(values) > 2 else 0.0
    result = {
        "benchmark": "sim",
        "date": time.strftime("%Y-%m-%d"),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.python_version()}",
        "objects": args.objects,
        "wall_s": round(wall1 - wall0, 2),
        "sim_s": round(sim1 - sim0, 2),
        "real_time_factor": round((sim1 - sim0) / (wall1 - wall0), 3),
        "real_time_factor_node": float(diagnostics.get("real_time_factor_achieved", "nan")),
        **{f"camera_{name}_rate_hz": round(rate, 2) for name, rate in rates.items()},
        "camera_default_rate_hz": {n: c.rate_hz for n, c in cell.cameras.items()},
    }
    print(f"{'figure':<34}{'value':>12}")
    for key, value in result.items():
        print(f"{key:<34}{value!s:>12}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as stream:
            json.dump(result, stream, indent=2)
    return 0 if result["real_time_factor"] >= 2.0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
