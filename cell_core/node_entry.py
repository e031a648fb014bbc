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

A fatal signal in a native library prints the Python stacks to the node's log, and so does a
SIGUSR1 (faulthandler).
"""

from __future__ import annotations

import ctypes
import faulthandler
import importlib
import os
import signal
import sys
from typing import NoReturn

BLAS_THREADS = {"OPENBLAS_NUM_THREADS": "1"}
NODES = ("sim_bridge_node", "perception_node", "planner_node", "task_node", "mock_driver_node")


def _stopped_while_starting(signum, frame) -> None:
    os.write(2, b"[shutdown] stopped while starting: nothing had started, leaving\n")
    os._exit(0)


def start(node: str) -> NoReturn:
    """Import ``<node>.node``, run its ``main()`` and exit with its status; a Ctrl-C during
    the import exits 0."""
    if node not in NODES:
        raise SystemExit(f"cell_core.node_entry: unknown node {node!r}; nodes: {', '.join(NODES)}")
    signal.signal(signal.SIGINT, _stopped_while_starting)
    # A fatal signal (SIGSEGV, SIGABRT, SIGBUS, SIGFPE, SIGILL) in a native library — during
    # the imports too — prints every thread's Python stack to stderr (the node's log) before
    # the process dies, instead of leaving an empty log.
    faulthandler.enable(all_threads=True)
    # `kill -USR1 <pid>` prints every thread's stack to the log, from here on (during the
    # imports too): a node that does not start or stop can be asked where it is.
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    for name, value in BLAS_THREADS.items():
        os.environ.setdefault(name, value)
    module = importlib.import_module(f"{node}.node")
    leave(module.main())


def leave(status: int) -> NoReturn:
    """End the process with ``status`` once the node has stopped, without the interpreter's
    teardown.

    By the time a node's ``main()`` returns, cell_core.node_main has closed what it owns
    (``close()``: worker threads joined, the render worker stopped, files written with
    ``with``), destroyed the node and shut the rclpy context down. What is left is the
    interpreter's finalization: rclpy's handles freed by the garbage collector and the
    middleware's static objects destroyed in C++ — where DDS stacks are known to hang now and
    then (eProsima/Fast-DDS#235 and #1921, ros2/rclpy#456). It is the one step of a stop that
    nothing here bounds. A stopped planner_node was still running 5 s after its Ctrl-C in one
    start/stop cycle in CI, with nothing in its log; where it was stuck was not recorded (the
    cycle test now asks a stuck node for its stacks). So the streams are flushed (Python's and
    C's: pybullet prints through C's stdout) and the process exits here."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed or gone: nothing more can reach it
            pass
    ctypes.CDLL(None).fflush(None)
    os._exit(status)


# The console scripts (`ros2 run pick_place_cell <node>`).
def sim_bridge_node() -> NoReturn:
    start("sim_bridge_node")


def perception_node() -> NoReturn:
    start("perception_node")


def planner_node() -> NoReturn:
    start("planner_node")


def task_node() -> NoReturn:
    start("task_node")


def mock_driver_node() -> NoReturn:
    start("mock_driver_node")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(f"usage: python -m cell_core.node_entry <node> [--ros-args ...]; "
                         f"nodes: {', '.join(NODES)}")
    name = sys.argv.pop(1)  # the rest is the node's own command line
    start(name)
