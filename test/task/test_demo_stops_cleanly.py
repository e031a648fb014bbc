"""Ctrl-C on ./cell demo mid-run leaves no node process behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from process_scan import cell_processes, node_processes, reap

from cell_launcher.processes import REPO_ROOT, node_environment


def test_ctrl_c_mid_run_leaves_no_node_behind(domain_id, tmp_path, robot_description_ok):
    out = tmp_path / "run"
    demo = subprocess.Popen(
        [sys.executable, "-m", "cell_launcher.demo", "--seed", "3", "--objects", "12",
         "--rtf", "0", "--out", str(out)],
        cwd=REPO_ROOT, env=node_environment(domain_id), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 120.0
        # Mid-run: all four nodes up for a while (the arm is moving by then).
        up_since = None
        while time.monotonic() < deadline:
            running = len(node_processes(domain_id)) == 4
            up_since = (up_since or time.monotonic()) if running else None
            if up_since is not None and time.monotonic() - up_since > 10.0:
                break
            assert demo.poll() is None, demo.stdout.read().decode(errors="replace")[-3000:]
            time.sleep(0.2)
        else:
            raise AssertionError("the demo did not get its four nodes running")
        os.kill(demo.pid, signal.SIGINT)
        demo.wait(timeout=60.0)
        # The nodes, the render worker and the demo itself: none left.
        assert cell_processes(domain_id) == []
    finally:
        reap(demo, domain_id)
