"""What a test of a lost driver watches over DDS: when the task node first says the driver is
silent (``task/status``) and when it next says it is back, and when each trajectory was sent
(wall clock, monotonic, as this process receives them)."""

from __future__ import annotations

import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus
from graph_probe import QOS
from trajectory_msgs.msg import JointTrajectory


class DriverWatch:
    def __init__(self, node):
        self._lock = threading.Lock()
        self.silent_at: float | None = None
        self.back_at: float | None = None  # the first "driver: ok" after silent_at
        self._sent: list[float] = []
        node.create_subscription(DiagnosticStatus, "task/status", self._on_status, 50)
        node.create_subscription(JointTrajectory, "arm_controller/joint_trajectory",
                                 self._on_trajectory, QOS)

    def _on_status(self, msg) -> None:
        values = {v.key: v.value for v in msg.values}
        with self._lock:
            if values.get("driver") == "silent" and self.silent_at is None:
                self.silent_at = time.monotonic()
            elif values.get("driver") == "ok" and self.silent_at is not None and \
                    self.back_at is None:
                self.back_at = time.monotonic()

    def _on_trajectory(self, msg) -> None:
        with self._lock:
            self._sent.append(time.monotonic())

    def sent(self) -> int:
        with self._lock:
            return len(self._sent)

    def sent_between(self, start: float, end: float = float("inf")) -> list[float]:
        with self._lock:
            return [t for t in self._sent if start < t < end]
