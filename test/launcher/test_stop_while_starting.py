"""A Ctrl-C while a node is still importing its libraries ends it at once with status 0.

Before cell_core.node_entry it raised KeyboardInterrupt inside open3d's import and the process
died by the signal (status -2), which the start/stop cycles caught in CI."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from cell_launcher.processes import REPO_ROOT, node_command, node_environment

IMPORTING_MARK = "_multiarray_umath"  # numpy's core: every node module imports it first
WAIT_FOR_IMPORTS_S = 10.0


def wait_until_importing(pid: int) -> None:
    """Until the process has numpy's core mapped: node_entry has installed its handler (it
    does before it imports the node's module) and the node's own imports are under way. A
    fixed 0.3 s after the start was past the imports of task_node now and then (0.35-0.55 s
    in all on this machine): the Ctrl-C then came while the node was being made."""
    deadline = time.monotonic() + WAIT_FOR_IMPORTS_S
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/maps") as maps:
                if IMPORTING_MARK in maps.read():
                    return
        except FileNotFoundError:
            return  # it has ended already: its output says why
        time.sleep(0.002)
    pytest.fail(f"process {pid} did not start importing numpy within {WAIT_FOR_IMPORTS_S} s")


@pytest.mark.parametrize("node", ["sim_bridge_node", "perception_node", "planner_node",
                                  "task_node"])
def test_ctrl_c_during_imports_exits_cleanly(domain_id, node):
    process = subprocess.Popen(node_command(node), cwd=REPO_ROOT,
                               env=node_environment(domain_id), stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, start_new_session=True)
    try:
        wait_until_importing(process.pid)
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=10.0)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    text = output.decode(errors="replace")
    assert process.returncode == 0, (process.returncode, text[-3000:])
    assert "stopped while starting" in text, text[-3000:]
    assert "Traceback" not in text, text[-3000:]


def test_unknown_node_is_refused_by_name():
    result = subprocess.run([sys.executable, "-m", "cell_core.node_entry", "perceptoin_node"],
                            cwd=REPO_ROOT, capture_output=True, text=True, timeout=30.0)
    assert result.returncode != 0
    assert "unknown node 'perceptoin_node'" in result.stderr
