"""50 start and stop cycles of the whole graph (issue 6): every node comes up on the graph, is
stopped with SIGINT (Ctrl-C, as the launcher stops it) at a varying moment of its start-up (the
planner mostly in the middle of its motion library build), and exits cleanly (status 0) within
5 s; no cycle hangs and no process is left behind."""

from __future__ import annotations

import os
import random
import signal
import time

import pytest
from process_scan import left_running

from cell_core.node_graph import read_node_graph
from cell_launcher.processes import NodeProcesses

CYCLES = int(os.environ.get("CELL_START_STOP_CYCLES", "50"))
CLEAN_EXIT_S = 5.0
UP_TIMEOUT_S = 90.0
STACKS_WAIT_S = 1.0  # for a stuck node to print its stacks
INTERPRETER_START_S = 0.5  # a process this young may not have installed any handler yet


def _graph_names(probe_node) -> set[str]:
    return {name for name, _ in probe_node.get_node_names_and_namespaces()}


@pytest.mark.timeout(60 * 30)
def test_whole_graph_starts_and_stops_cleanly_many_times(ros_context, domain_id, tmp_path,
                                                         robot_description_ok):
    import rclpy

    graph = read_node_graph()
    expected = {launch.node for launch in graph}
    overrides = {
        "sim_bridge_node": {"real_time_factor": 1.0},
        # Nominal bins: the planner starts its motion library build at once, so the stops
        # land inside it (a build stopped is not cached, so every cycle builds again).
        "planner_node": {"library_grid_points": 1, "rrt_star_budget_s": 0.5,
                         "cache_dir": str(tmp_path / "cache"), "bins_from_perception": False},
        "task_node": {"autostart": False},
    }
    delays = random.Random(6).choices([0.0, 0.5, 1.0, 2.0, 4.0], k=CYCLES)
    probe = rclpy.create_node("start_stop_probe", context=ros_context)
    slowest = {}
    try:
        for cycle, delay_s in enumerate(delays):
            log_dir = tmp_path / f"cycle_{cycle}"
            with NodeProcesses(domain_id, log_dir=str(log_dir)) as processes:
                nodes = processes.start_graph(graph, overrides)
                deadline = time.monotonic() + UP_TIMEOUT_S
                while not expected <= _graph_names(probe):
                    dead = [n for n, p in nodes.items() if not p.alive()]
                    assert not dead, (cycle, dead, nodes[dead[0]].popen.returncode,
                                      nodes[dead[0]].output()[-2000:])
                    assert time.monotonic() < deadline, (cycle, "not all up",
                                                          _graph_names(probe))
                    time.sleep(0.1)
                # DDS lists the last cycle's nodes until their lease runs out, so "all up" may
                # be seen at once. A SIGINT in a process's first moments, before the interpreter
                # has reached cell_core.node_entry's handler, ends any Python program by the
                # signal; from there on a node exits 0 (during its imports too).
                youngest_s = time.monotonic() - max(p.started_s for p in nodes.values())
                time.sleep(max(0.0, INTERPRETER_START_S - youngest_s) + delay_s)
                asked = time.monotonic()
                for process in nodes.values():
                    os.killpg(process.popen.pid, signal.SIGINT)
                for name, process in nodes.items():
                    left_s = max(0.0, asked + CLEAN_EXIT_S - time.monotonic())
                    try:
                        code = process.popen.wait(timeout=left_s)
                    except Exception as error:  # noqa: BLE001 - reported with the log
                        # Where it is stuck: every thread's stack to its log (faulthandler
                        # on SIGUSR1, cell_core.node_entry), then the whole log.
                        os.kill(process.popen.pid, signal.SIGUSR1)
                        time.sleep(STACKS_WAIT_S)
                        print(f"--- {name}, cycle {cycle}: the whole log ---\n{process.output()}")
                        raise AssertionError(
                            f"cycle {cycle} (stopped {delay_s} s after up): {name} did not exit "
                            f"within {CLEAN_EXIT_S} s of SIGINT\n{process.output()[-2000:]}"
                        ) from error
                    if code != 0:
                        print(f"--- {name}, cycle {cycle}: the whole log ---\n{process.output()}")
                    assert code == 0, (cycle, name, code, process.output()[-2000:])
                    slowest[name] = max(slowest.get(name, 0.0), time.monotonic() - asked)
            left = left_running(domain_id)
            assert not left, f"cycle {cycle}: processes left running: {left}"
    finally:
        probe.destroy_node()
    print(f"{CYCLES} cycles; slowest clean exit per node [s]: "
          + ", ".join(f"{n} {t:.2f}" for n, t in sorted(slowest.items())))
