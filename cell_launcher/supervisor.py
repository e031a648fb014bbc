"""Respawn: a node of the graph that exits is started again, after a delay, a bounded number of
times (launch_ros's ``respawn``, ``respawn_delay`` and ``respawn_max_retries``, from
config/cell_nodes.yaml). The others carry on meanwhile: every node rebuilds what it needs from
the graph (the task node senses the world again), so a restarted node continues the run.

``Supervisor.check()`` is called from the launcher's loop; it never sleeps. It returns the
nodes that are down for good (respawn off, or retries used up), which stop the cell.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from cell_core.node_graph import NodeLaunch
from cell_launcher.processes import ManagedProcess, NodeProcesses


@dataclass(frozen=True)
class SupervisorEvent:
    wall_s: float  # time.monotonic() of the event
    node: str
    what: str  # "exited" (with its status) or "respawned"
    exit_code: int | None = None


class Supervisor:
    def __init__(self, processes: NodeProcesses, running: dict[str, ManagedProcess],
                 launches, clock=time.monotonic):
        self._processes = processes
        self.running = running  # node name -> its process now (updated on respawn)
        self._launches: dict[str, NodeLaunch] = {launch.node: launch for launch in launches}
        self._clock = clock
        self._due_s: dict[str, float] = {}  # node -> when it is started again
        self.respawns: dict[str, int] = {name: 0 for name in running}
        self.events: list[SupervisorEvent] = []
        self._given_up: set[str] = set()

    def check(self) -> list[str]:
        """Notice exits and start the respawns that are due; returns the nodes that exited
        since the last call and will not come back."""
        now_s = self._clock()
        failed = []
        for name, process in list(self.running.items()):
            if process.alive() or name in self._given_up:
                continue
            launch = self._launches.get(name)
            if name not in self._due_s:
                self.events.append(SupervisorEvent(now_s, name, "exited", process.popen.poll()))
                if launch is None or not launch.respawn or \
                        self.respawns[name] >= launch.respawn_max_retries:
                    self._given_up.add(name)
                    failed.append(name)
                    continue
                self._due_s[name] = now_s + launch.respawn_delay_s
            if now_s >= self._due_s[name]:
                del self._due_s[name]
                self.respawns[name] += 1
                self.running[name] = self._processes.restart(process)
                self.events.append(SupervisorEvent(now_s, name, "respawned"))
        return failed

    def waiting(self) -> list[str]:
        """Nodes that exited and are waiting for their respawn."""
        return sorted(self._due_s)
