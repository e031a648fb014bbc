"""Planner request envelopes on standard message types: ids, options and request pairing.

No rclpy here (the node converts messages to these plain values). A request is identified by
its header stamp (the requester's clock when it asked, unique per request); options ride in the
``header.frame_id`` of the message that carries the start state, as ``key=value`` pairs joined
by ``;`` (JointTrajectory and JointState have no frame of their own). See docs/interfaces.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cell_core.errors import CellError
from cell_core.poses import tilt_from_down_deg

HELD_NONE = "none"
START_CURRENT = "current"
START_PLANNED = "planned"
# The planner knows the bins, not what lies in them: a rounded corner may only cut so much
# off the lines the requester chose clear of what it has seen.
MAX_BLEND_M = 0.05


class RequestError(CellError):
    pass


@dataclass(frozen=True)
class RequestOptions:
    held: str = HELD_NONE  # none, envelope, a catalogue object name or box:X,Y,Z[,YAW_DEG]
    start: str = START_CURRENT  # current: checked against /joint_states; planned: trusted
    budget_s: float | None = None  # online planning time budget; None: the node's default
    speed: float = 1.0  # fraction of the joint velocity and acceleration limits
    # Cartesian only: reach the first waypoint by a joint move, in the posture the straight
    # tool line from this named configuration reaches it in ("": a straight line from start).
    via: str = ""
    # Cartesian only: corners taken without stopping, the tool at most this far [m] of travel
    # off each corner (planner_node/blending.py); 0: at rest at every waypoint.
    blend_m: float = 0.0


def parse_options(text: str) -> RequestOptions:
    """``"held=envelope;start=planned;budget_s=0.5;speed=0.2;via=above_source;blend_m=0.02"``
    to options; '' gives the defaults."""
    values: dict[str, str] = {}
    for item in filter(None, (part.strip() for part in text.split(";"))):
        key, separator, value = item.partition("=")
        if not separator or not key.strip() or not value.strip():
            raise RequestError(f"option {item!r} in {text!r} is not key=value")
        values[key.strip()] = value.strip()
    unknown = set(values) - {"held", "start", "budget_s", "speed", "via", "blend_m"}
    if unknown:
        raise RequestError(f"unknown option(s) {sorted(unknown)} in {text!r}; known: held, "
                           "start, budget_s, speed, via, blend_m")
    start = values.get("start", START_CURRENT)
    if start not in (START_CURRENT, START_PLANNED):
        raise RequestError(f"start={start!r} is not {START_CURRENT!r} or {START_PLANNED!r}")
    budget = _number(values, "budget_s", None, lambda v: 0.0 < v <= 60.0, "(0, 60]")
    speed = _number(values, "speed", 1.0, lambda v: 0.01 <= v <= 1.0, "[0.01, 1]")
    blend = _number(values, "blend_m", 0.0, lambda v: 0.0 <= v <= MAX_BLEND_M,
                    f"[0, {MAX_BLEND_M}]")
    return RequestOptions(held=values.get("held", HELD_NONE), start=start, budget_s=budget,
                          speed=speed, via=values.get("via", ""), blend_m=blend)


def _number(values: dict, key: str, default, in_range, range_text: str):
    """Option ``key`` as a finite number in its range, or ``default`` when it is not given."""
    if key not in values:
        return default
    try:
        number = float(values[key])
    except ValueError:
        number = math.nan
    if not math.isfinite(number) or not in_range(number):
        raise RequestError(f"{key}={values[key]!r} is not a number in {range_text}")
    return number


def describe_request(start_rad, goal_or_poses, kind: str) -> str:
    """What a request asked for, in one line for the log of its failure: the start [rad], and
    a joint goal [rad] or each waypoint's tool position [m] and tilt from straight down [deg],
    so a refused descend can be planned again offline from the log alone."""
    start = "start [rad] " + ", ".join(f"{v:.4f}" for v in np.asarray(start_rad, dtype=float))
    if kind == "joint":
        goal = ", ".join(f"{v:.4f}" for v in np.asarray(goal_or_poses, dtype=float))
        return f"{start}; goal [rad] {goal}"
    waypoints = []
    for pose in goal_or_poses:
        pose = np.asarray(pose, dtype=float)
        waypoints.append("({:.4f}, {:.4f}, {:.4f}) tilt {:.1f}".format(
            *pose[:3, 3], tilt_from_down_deg(pose)))
    return f"{start}; waypoints [m, deg] " + "; ".join(waypoints)


class RequestPairer:
    """Pairs the two halves of a Cartesian request (waypoints and start state) by request id,
    like an exact-time synchronizer; a half left alone longer than ``timeout_s`` expires."""

    def __init__(self, timeout_s: float):
        self.timeout_s = timeout_s
        self._waypoints: dict[str, tuple[float, object]] = {}
        self._starts: dict[str, tuple[float, object]] = {}

    def add_waypoints(self, key: str, value, now_s: float):
        return self._add(key, value, now_s, self._waypoints, self._starts, first=True)

    def add_start(self, key: str, value, now_s: float):
        return self._add(key, value, now_s, self._starts, self._waypoints, first=False)

    def _add(self, key, value, now_s, mine, theirs, first: bool):
        """The (waypoints, start) pair when this completes one, else None."""
        if key in theirs:
            _, other = theirs.pop(key)
            return (value, other) if first else (other, value)
        mine[key] = (now_s, value)
        return None

    def expire(self, now_s: float) -> list[tuple[str, str]]:
        """(request id, missing half) of every half that waited too long; they are dropped."""
        expired = []
        for halves, missing in ((self._waypoints, "start state"), (self._starts, "waypoints")):
            for key in [k for k, (t, _) in halves.items() if now_s - t > self.timeout_s]:
                del halves[key]
                expired.append((key, missing))
        return expired
