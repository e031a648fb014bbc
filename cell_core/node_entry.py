"""Where every node process starts: ``ros2 run pick_place_cell <node>`` (the console scripts
in setup.py), ``./cell run <node>`` and the launcher (``python -m cell_core.node_entry <node>``).

A node's module imports open3d, pybullet or OMPL before its ``main()`` can install the node's
Ctrl-C handling (cell_core.node_main), which takes a second or two on this machine. A Ctrl-C
in that window used to raise KeyboardInterrupt inside an import and end the process by the
signal (status -2: one start/stop cycle in 50 in CI). So the SIGINT handler here comes first:
until the node's own handler replaces it, a Ctrl-C ends the process at once with status 0 —
nothing has started yet (no rclpy context, no child process, no file written), so there is
nothing to clean up.

It also sets OpenBLAS to one thread (unless the environment says otherwise) before numpy is
imported. The cell runs four processes on a few cores; OpenBLAS's own threads then wait for
each other: one (307200, 3) @ (3, 3) product took 68 ms with two threads on this 2-core
machine under load, and 2.4 ms with one.

A fatal signal in a native library prints the Python stacks to the node's log (faulthandler).
"""

from __future__ import annotations

import faulthandler
import importlib
import os
import signal
import sys

BLAS_THREADS = {"OPENBLAS_NUM_THREADS": "1"}
NODES = ("sim_bridge_node", "perception_node", "planner_node", "task_node", "mock_driver_node")


def _stopped_while_starting(signum, frame) -> None:
    os.write(2, b"[shutdown] stopped while starting: nothing had started, leaving\n")
    os._exit(0)


def start(node: str) -> int:
    """Import ``<node>.node`` and run its ``main()``; a Ctrl-C during the import exits 0."""
    if node not in NODES:
        raise SystemExit(f"cell_core.node_entry: unknown node {node!r}; nodes: {', '.join(NODES)}")
    signal.signal(signal.SIGINT, _stopped_while_starting)
    # A fatal signal (SIGSEGV, SIGABRT, SIGBUS, SIGFPE, SIGILL) in a native library — during
    # the imports too — prints every thread's Python stack to stderr (the node's log) before
    # the process dies, instead of leaving an empty log.
    faulthandler.enable(all_threads=True)
    for name, value in BLAS_THREADS.items():
        os.environ.setdefault(name, value)
    module = importlib.import_module(f"{node}.node")
    return module.main()


# The console scripts (`ros2 run pick_place_cell <node>`).
def sim_bridge_node() -> int:
    return start("sim_bridge_node")


def perception_node() -> int:
    return start("perception_node")


def planner_node() -> int:
    return start("planner_node")


def task_node() -> int:
    return start("task_node")


def mock_driver_node() -> int:
    return start("mock_driver_node")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(f"usage: python -m cell_core.node_entry <node> [--ros-args ...]; "
                         f"nodes: {', '.join(NODES)}")
    name = sys.argv.pop(1)  # the rest is the node's own command line
    sys.exit(start(name))
