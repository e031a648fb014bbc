"""Start node processes in their own session and reap them, whatever happens.

Used by the launcher, the benchmarks and the integration tests. Each node runs as
``python -m cell_core.node_entry <node> --ros-args ...`` in a new session (process group), so
stopping it also stops anything it spawned (the sim bridge's render worker). ``NodeProcesses``
is a context manager: leaving it, normally or by an exception, stops every process it started:
SIGINT, then SIGTERM, then SIGKILL, each with a deadline.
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
    command = [sys.executable, "-m", "cell_core.node_entry", node, "--ros-args"]
    for path in params_files:
        command += ["--params-file", path]
    for name, value in (parameters or {}).items():
        if isinstance(value, bool):
            value = "true" if value else "false"
        command += ["-p", f"{name}:={value}"]
    for source, target in (remaps or {}).items():
        command += ["-r", f"{source}:={target}"]
    return command


def recorder_command(output_path: str, image_rate_hz: float) -> list[str]:
    """The MCAP recorder (cell_launcher/recorder.py) as a process of its own."""
    return [sys.executable, "-m", "cell_launcher.recorder", "--ros-args",
            "-p", f"output_path:={output_path}", "-p", f"image_rate_hz:={float(image_rate_hz)}"]


def live_view_command(port: int) -> list[str]:
    """The Foxglove live view (cell_launcher/live_view.py) as a process of its own."""
    return [sys.executable, "-m", "cell_launcher.live_view", "--ros-args",
            "-p", f"port:={int(port)}"]


@dataclass
class ManagedProcess:
    name: str
    popen: subprocess.Popen
    log_path: str | None = None
    started_s: float = field(default_factory=time.monotonic)
    command: tuple[str, ...] = ()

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


def interrupt_on_termination() -> None:
    """SIGTERM (a CI timeout, ``timeout``, a supervisor) raises KeyboardInterrupt in the main
    thread, as SIGINT does, so every ``with NodeProcesses`` on the way out stops its nodes;
    without it a bench ended by SIGTERM left all four nodes running. SIGINT is set back to
    Python's handler: a process started in the background by a non-interactive shell
    inherits it ignored. Call it from a command's main thread."""
    def interrupt(signum, _frame):
        raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")

    signal.signal(signal.SIGTERM, interrupt)
    signal.signal(signal.SIGINT, signal.default_int_handler)


class NodeProcesses:
    """Processes started for one run; all reaped on exit."""

    def __init__(self, domain_id: int, log_dir: str | None = None, env_extra=None):
        self.domain_id = domain_id
        self.log_dir = log_dir
        self.env = node_environment(domain_id, env_extra)
        self.processes: list[ManagedProcess] = []

    def start(self, name: str, command: list[str], append_log: bool = False) -> ManagedProcess:
        log_path = None
        stdout = subprocess.DEVNULL
        if self.log_dir:
            os.makedirs(self.log_dir, exist_ok=True)
            log_path = os.path.join(self.log_dir, f"{name}.log")
            stdout = open(log_path, "a" if append_log else "w",  # noqa: SIM115 - closed below
                          encoding="utf-8")
        popen = subprocess.Popen(command, env=self.env, stdout=stdout,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                 start_new_session=True)
        if stdout is not subprocess.DEVNULL:
            stdout.close()
        process = ManagedProcess(name, popen, log_path, command=tuple(command))
        self.processes.append(process)
        return process

    def restart(self, process: ManagedProcess) -> ManagedProcess:
        """The same command again, its output appended to the same log (the crash stays
        readable above the restart); what is left of the old process group is killed first."""
        stop_process(process, grace_s=0.5)
        self.processes.remove(process)
        return self.start(process.name, list(process.command), append_log=True)

    def start_node(self, node: str, **kwargs) -> ManagedProcess:
        return self.start(node, node_command(node, **kwargs))

    def start_graph(self, launches, overrides: dict | None = None) -> dict[str, ManagedProcess]:
        """Start every node of a node graph (``cell_core.node_graph``), in its order.

        ``overrides`` maps a node to parameters set on top of the graph's own (a run's seed).
        """
        overrides = overrides or {}
        unknown = set(overrides) - {launch.node for launch in launches}
        if unknown:
            raise ValueError(f"parameter overrides for nodes not in the graph: {sorted(unknown)}")
        return {launch.node: self.start_node(
                    launch.node, params_files=list(launch.params_files),
                    parameters={**launch.parameters, **overrides.get(launch.node, {})})
                for launch in launches}

    def stop_all(self) -> dict:
        return {p.name: stop_process(p) for p in reversed(self.processes)}

    def __enter__(self) -> NodeProcesses:
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()
