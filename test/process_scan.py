"""The cell's node processes still running in a domain, found in /proc (to prove none is left)."""

from __future__ import annotations

import os
import time

MARKS = (b"cell_core.node_entry", b"multiprocessing.spawn", b"cell_launcher.")


def cell_processes(domain_id: int, marks=MARKS) -> list[int]:
    """PIDs of the cell's processes running in ``domain_id``: nodes, their spawned workers (the
    sim bridge's render worker), the recorder and the live view, by command line and
    environment."""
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
        in_domain = f"ROS_DOMAIN_ID={domain_id}".encode() in environment
        if in_domain and any(mark in command for mark in marks):
            found.append(int(entry))
    return found


def left_running(domain_id: int, grace_s: float = 2.0) -> dict[int, str]:
    """The cell's processes still running in ``domain_id`` ``grace_s`` after they were all
    stopped, by PID with their command lines. A process killed by its group's SIGKILL (a
    worker whose node had exited) takes a moment to leave /proc on a loaded machine; one
    still there after the grace is left over."""
    deadline = time.monotonic() + grace_s
    while (found := cell_processes(domain_id)) and time.monotonic() < deadline:
        time.sleep(0.05)
    commands = {}
    for pid in found:
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as stream:
                commands[pid] = stream.read().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue  # gone since
    return commands


def node_processes(domain_id: int) -> list[int]:
    """PIDs of the node processes alone (what the launcher starts for the graph's nodes)."""
    return cell_processes(domain_id, marks=(b"cell_core.node_entry",))


def reap(process, domain_id: int) -> None:
    """A test's last word on what it started: ``process`` (a session leader) and its group
    killed if it is still running, and any cell process left in ``domain_id``."""
    import signal

    if process.poll() is None:
        os.killpg(process.pid, signal.SIGKILL)
        process.wait()
    for pid in cell_processes(domain_id):
        os.kill(pid, signal.SIGKILL)
