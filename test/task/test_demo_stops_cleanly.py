"""Ctrl-C on ./cell demo mid-run leaves no node process behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from cell_launcher.processes import REPO_ROOT, node_environment


def cell_processes(domain_id: int) -> list[int]:
    """PIDs of node processes running in ``domain_id`` (by their environment)."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as stream:
                command = stream.read().replace(b"\0", b" ")
            with open(f"/proc/{entry}/environ", "rb") as stream:
                environment = stream.read().split(b"\0")
        except OSError:
            continue
        if b"_node.node" in command and f"ROS_DOMAIN_ID={domain_id}".encode() in environment:
            found.append(int(entry))
    return found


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
            running = len(cell_processes(domain_id)) == 4
            up_since = (up_since or time.monotonic()) if running else None
            if up_since is not None and time.monotonic() - up_since > 10.0:
                break
            assert demo.poll() is None, demo.stdout.read().decode(errors="replace")[-3000:]
            time.sleep(0.2)
        else:
            raise AssertionError("the demo did not get its four nodes running")
        os.kill(demo.pid, signal.SIGINT)
        demo.wait(timeout=60.0)
        assert cell_processes(domain_id) == []
    finally:
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGKILL)
            demo.wait()
        for pid in cell_processes(domain_id):
            os.kill(pid, signal.SIGKILL)
