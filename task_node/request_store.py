"""Which entries of the task node's request stores (planner answers, detection requests) to
drop. No rclpy here.

An answer nobody read (a fallback not needed, a lift planned again, someone else's request) is
dropped once it is ``STORE_HORIZON_S`` old, so the store stays small. A request not answered
yet is kept ten times longer: the run may still wait for it, and sending it again needs it
(its node died and is respawning; waiting out three deadlines alone takes 30 s). Only a request
given up on grows that old.
"""

from __future__ import annotations

STORE_HORIZON_S = 30.0  # [sim s]
ABANDONED_S = 10 * STORE_HORIZON_S  # [sim s]


def expired(requested_s: dict[str, float], answered: set[str] | dict, now_s: float) -> list:
    """Keys of ``requested_s`` (key -> sim time of the request) to drop at ``now_s``."""
    return [key for key, at_s in requested_s.items()
            if at_s < now_s - (STORE_HORIZON_S if key in answered else ABANDONED_S)]


def stamp_s(key: str) -> float:
    """The sim time a detection key (a request's stamp, stamp_key) stands for; -inf for a key
    that is not one (an answer from elsewhere on the topic), so it is dropped first."""
    try:
        return float(key)
    except ValueError:
        return float("-inf")
