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

STOP_AFTER_S = 0.3  # well inside the 1.5-3 s each node spends importing on this machine


@pytest.mark.parametrize("node", ["sim_bridge_node", "perception_node", "planner_node",
                                  "task_node"])
def test_ctrl_c_during_imports_exits_cleanly(domain_id, node):
    process = subprocess.Popen(node_command(node), cwd=REPO_ROOT,
                               env=node_environment(domain_id), stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, start_new_session=True)
    try:
        time.sleep(STOP_AFTER_S)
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
