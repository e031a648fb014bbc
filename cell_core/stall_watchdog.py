"""A loop that stops making progress ends its process, so that its launcher starts it again.

A thread blocked for good inside a C call (a DDS write into the shared-memory port of a process
killed with SIGKILL while it held that port's lock never returns: Fast DDS's SHM transport,
which rmw_fastrtps always adds under ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) leaves a process
that is alive and silent: no crash for the supervisor to see, and the nodes that wait for it
wait forever. ``StallWatchdog`` turns that into an exit: a loop feeds it at each turn, and a
loop that has not fed it for ``limit_s`` (wall clock) has every thread's Python traceback
written to stderr (the node's log: where it stood) and the process ended with status 1.

It is ``faulthandler.dump_traceback_later``: its timer is a C thread that needs neither the GIL
nor the stalled thread, so it fires where a Python watchdog thread could not run (a blocked
call that holds the GIL). faulthandler keeps one such timer per process, so one watchdog may be
armed at a time. Arming starts a thread, so a feed re-arms at most every ``limit_s / 4``: a
stall is acted on between 0.75 and 1.0 x ``limit_s`` after the last turn.
"""

from __future__ import annotations

import faulthandler
import sys
import threading
import time
from typing import TextIO

_armed_lock = threading.Lock()
_armed: StallWatchdog | None = None  # the one faulthandler timer of this process


class WatchdogInUse(RuntimeError):
    """Another StallWatchdog of this process is armed (faulthandler keeps one timer)."""


class StallWatchdog:
    """Ends the process when ``feed`` has not been called for ``limit_s`` (wall clock)."""

    def __init__(self, limit_s: float, what: str, stream: TextIO | None = None):
        if not limit_s > 0.0:
            raise ValueError(f"stall limit must be > 0 s, got {limit_s!r} ({what})")
        self.limit_s = float(limit_s)
        self.what = what
        self._stream = stream if stream is not None else sys.stderr
        self._armed_at: float | None = None
        self._armed_for_s = self.limit_s

    def start(self) -> StallWatchdog:
        global _armed
        with _armed_lock:
            if _armed is not None and _armed is not self:
                raise WatchdogInUse(f"{self.what}: the stall watchdog of {_armed.what} is armed")
            _armed = self
        self._arm(self.limit_s)
        print(f"stall watchdog: {self.what} not progressing for {self.limit_s:g} s (wall) "
              "ends this process (tracebacks, then exit status 1)", file=self._stream,
              flush=True)
        return self

    def feed(self, limit_s: float | None = None) -> None:
        """The loop made progress. ``limit_s``: this once, allow that long until the next feed
        (a long step, such as a scene reset); the usual limit again at the next feed. Nothing
        before ``start`` or after ``stop``."""
        if self._armed_at is None:
            return
        now = time.monotonic()
        if limit_s is not None:
            self._arm(max(float(limit_s), self.limit_s))
        elif self._armed_for_s != self.limit_s or now - self._armed_at >= self.limit_s / 4.0:
            self._arm(self.limit_s)

    def stop(self) -> None:
        global _armed
        with _armed_lock:
            if _armed is self:
                faulthandler.cancel_dump_traceback_later()
                _armed = None
        self._armed_at = None

    def __enter__(self) -> StallWatchdog:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _arm(self, limit_s: float) -> None:
        self._armed_at, self._armed_for_s = time.monotonic(), limit_s
        # At the timeout faulthandler writes "Timeout (h:mm:ss)!" and each thread's traceback
        # (the stalled one's ends in the call that blocked), then _exit(1).
        faulthandler.dump_traceback_later(limit_s, repeat=False, file=self._stream, exit=True)
