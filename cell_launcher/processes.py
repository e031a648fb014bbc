"""Start node processes in their own session and reap them, whatever happens.

Used by the launcher, the benchmarks and the integration tests. Each node runs as
``python -m <node>.node --ros-args ...`` in a new session (process group), so stopping it also
stops anything it spawned (the sim bridge's render worker). ``NodeProcesses`` is a context
manager: leaving it, normally or by an exception, stops every process it started: SIGINT, then
SIGTERM, then SIGKILL, each with a deadline.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def node_environment(domain_id: int, extra: dict | None = None) -> dict:
    """The environment of a cell process: its own DDS domain, discovery kept on this host."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONPATH"] = REPO_ROOT + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra or {})
    return env


def node_command(node: str, params_files=(), parameters: dict | None = None,
                 remaps: dict | None = None) -> list[str]:
    command = [sys.executable, "-m", f"{node}.node", "--ros-args"]
    for path in params_files:
        command += ["--params-file", path]
    for name, value in (parameters or {}).items():
        if isinstance(value, bool):
            value = "true" if value else "false"
        command += ["-p", f"{name}:={value}"]
    for source, target in (remaps or {}).items():
        command += ["-r", f"{source}:={target}"]
    return command


@dataclass
class ManagedProcess:
    name: str
    popen: subprocess.Popen
    log_path: str | None = None
    started_s: float = field(default_factory=time.monotonic)

    def alive(self) -> bool:
        return self.popen.poll() is None

    def output(self) -> str:
        if self.log_path and os.path.exists(self.log_path):
            with open(self.log_path, encoding="utf-8", errors="replace") as stream:
                return stream.read()
        return ""


def _signal_group(popen: subprocess.Popen, signum: int) -> None:
    try:
        os.killpg(popen.pid, signum)
    except (ProcessLookupError, PermissionError):
        pass


def stop_process(process: ManagedProcess, grace_s: float = 5.0) -> int | None:
    """SIGINT, then SIGTERM, then SIGKILL to the process group; returns the exit code."""
    for signum, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 2.0),
                           (signal.SIGKILL, 2.0)):
        if process.popen.poll() is not None:
            break
        _signal_group(process.popen, signum)
        try:
            process.popen.wait(timeout=wait_s)
        except subprocess.TimeoutExpired:
            continue
    # The leader may be gone while a child of its group lives on: make sure the group is gone.
    _signal_group(process.popen, signal.SIGKILL)
    return process.popen.poll()


class NodeProcesses:
    """Processes started for one run; all reaped on exit."""

    def __init__(self, domain_id: int, log_dir: str | None = None, env_extra=None):
        self.domain_id = domain_id
        self.log_dir = log_dir
        self.env = node_environment(domain_id, env_extra)
        self.processes: list[ManagedProcess] = []

    def start(self, name: str, command: list[str]) -> ManagedProcess:
        log_path = None
        stdout = subprocess.DEVNULL
        if self.log_dir:
            os.makedirs(self.log_dir, exist_ok=True)
            log_path = os.path.join(self.log_dir, f"{name}.log")
            stdout = open(log_path, "w", encoding="utf-8")  # noqa: SIM115 - closed on exit
        popen = subprocess.Popen(command, env=self.env, stdout=stdout,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 start_new_session=True)
        if stdout is not subprocess.DEVNULL:
            stdout.close()
        process = ManagedProcess(name, popen, log_path)
        self.processes.append(process)
        return process

    def start_node(self, node: str, **kwargs) -> ManagedProcess:
        return self.start(node, node_command(node, **kwargs))

    def stop_all(self) -> dict:
        return {p.name: stop_process(p) for p in reversed(self.processes)}

    def __enter__(self) -> NodeProcesses:
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()
