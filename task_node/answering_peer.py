"""Whether the node that should answer a request is still the one it was sent to. No rclpy here.

A request goes out on a volatile topic; a node that crashes takes its pending requests with it,
and the launcher respawns it. The task node tells a respawned node by its subscription endpoint
ids, not by a count: DDS lists a killed node until its lease runs out, and may drop that entry
and list the successor between two looks, so the count stays the same.
"""

from __future__ import annotations

import time
from collections.abc import Callable

GONE = "gone"  # no node of that name subscribes
RETURNED = "returned"  # a subscription the request was not sent to


class AnsweringPeer:
    """Polls ``ids_now()`` (the endpoint ids of the answering node's subscriptions) at most
    every ``check_s`` of ``clock()``. ``sent_to``: the ids when the request was published, so a
    node that subscribed between the sending and the start of the wait counts as returned (a
    request sent to a dead node is often waited on only after its successor is up)."""

    def __init__(self, ids_now: Callable[[], frozenset], sent_to: frozenset | None,
                 check_s: float, clock: Callable[[], float] = time.monotonic):
        self._ids_now, self._check_s, self._clock = ids_now, check_s, clock
        self._ids = ids_now()
        self._checked_s = clock()
        self._event = RETURNED if sent_to is not None and self._ids - sent_to else None

    def event(self) -> str | None:
        """GONE, RETURNED or None; an event stays until ``clear``."""
        if self._event is None and self._clock() - self._checked_s > self._check_s:
            self._checked_s = self._clock()
            ids = self._ids_now()
            if not ids:
                self._event = GONE
            elif ids - self._ids:
                self._event = RETURNED
            self._ids = ids
        return self._event

    def clear(self) -> None:
        """After the request was sent again: what subscribes now is what it went to."""
        self._event = None
        self._ids = self._ids_now()
        self._checked_s = self._clock()
