"""The launcher's respawn (cell_launcher/supervisor.py) on real processes: a node that exits is
started again after its delay with its log kept, at most respawn_max_retries times, and then
reported as down for good; a node without respawn is reported at once."""

from __future__ import annotations

import sys
import time

from cell_core.node_graph import NodeLaunch
from cell_launcher.processes import NodeProcesses
from cell_launcher.supervisor import Supervisor


class Clock:
    def __init__(self):
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


def _wait_dead(process, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while process.alive():
        assert time.monotonic() < deadline, f"{process.name} still running"
        time.sleep(0.02)


def _crashing(text: str) -> list[str]:
    return [sys.executable, "-c", f"print({text!r}); raise SystemExit(3)"]


def test_exited_node_is_respawned_after_its_delay_then_given_up(tmp_path):
    clock = Clock()
    launch = NodeLaunch("perception_node", (), respawn=True, respawn_delay_s=2.0,
                        respawn_max_retries=2)
    with NodeProcesses(domain_id=0, log_dir=str(tmp_path)) as processes:
        running = {"perception_node": processes.start("perception_node", _crashing("first"))}
        supervisor = Supervisor(processes, running, [launch], clock=clock)
        for attempt in range(launch.respawn_max_retries):
            _wait_dead(running["perception_node"])
            assert supervisor.check() == []
            assert supervisor.waiting() == ["perception_node"]
            clock.now_s += 1.9
            before = running["perception_node"]
            assert supervisor.check() == [] and running["perception_node"] is before  # not yet
            clock.now_s += 0.2
            assert supervisor.check() == []
            assert running["perception_node"] is not before, attempt  # started again
            assert supervisor.respawns["perception_node"] == attempt + 1
        _wait_dead(running["perception_node"])
        assert supervisor.check() == ["perception_node"]  # retries used up
        assert supervisor.check() == []  # reported once
        log = running["perception_node"].output()
    assert log.count("first") == 1 + launch.respawn_max_retries  # one log, every run in it
    assert [(e.node, e.what, e.exit_code) for e in supervisor.events] == [
        ("perception_node", "exited", 3), ("perception_node", "respawned", None)] * 2 + [
        ("perception_node", "exited", 3)]


def test_node_without_respawn_is_reported_at_once_and_others_keep_running(tmp_path):
    clock = Clock()
    launches = [NodeLaunch("planner_node", (), respawn=False),
                NodeLaunch("task_node", (), respawn=True)]
    with NodeProcesses(domain_id=0, log_dir=str(tmp_path)) as processes:
        running = {
            "planner_node": processes.start("planner_node", _crashing("planner")),
            "task_node": processes.start("task_node", [sys.executable, "-c",
                                                       "import time; time.sleep(60)"]),
        }
        supervisor = Supervisor(processes, running, launches, clock=clock)
        _wait_dead(running["planner_node"])
        assert supervisor.check() == ["planner_node"]
        assert running["task_node"].alive()
        assert supervisor.waiting() == []
