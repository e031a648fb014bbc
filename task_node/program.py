"""The bin-transfer task program: every phase and transition of a pick cycle, in one place.

No rclpy here: the program runs on its own thread and talks to the cell through ``CellIo``
(the node implements it over topics; tests can fake it). Every wait has a deadline. A cycle:

    SENSE ─> PLAN_DESCEND ─> DESCEND (suction on) ─> GRASP? ──no──> RETREAT ─> SENSE
                                                       │yes
    RETURN <─ RAISE <─ RELEASE (suction off) <─ PLACE <─ TRANSFER <─ LIFT

Async mode (the warehouse pipeline's overlap): the transfer, placing and return motions are
requested while the arm descends; once the arm carrying object k is well out of the source
camera's view (most of the way through the transfer), the source bin is sensed and object
k+1's descend is planned from the above-source configuration, so both are ready when the arm
comes back. The target camera's look after each placement is read a cycle later: it verifies
that placement and says where the next object goes.
Sequential mode (the baseline): sense, then plan, then move, nothing ahead. Everything else is
the same. Every pick records when the arm moved and when it waited, and for what.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from cell_core.errors import CellError
from task_node.grasp import (
    along_tool_z,
    held_box_in_tool,
    keep_yaw,
    object_at,
    toward_vertical,
    turned_about_z,
)

CONTACT_REPLAN_RAD = 0.008  # stopped this far from the planned contact: plan the lift again
SETTLE_AFTER_CONTACT_S = 0.5  # longest wait for the arm to come to rest before replanning
YAW_RETRIES_DEG = (90.0, -90.0, 180.0)  # cup turns tried when a descend cannot be planned
PILE_CLEARANCE_M = 0.02  # a placed object's bottom this far above the pile under it
PLACED_MIN_PX = 15  # the target bin's occupied pixels must grow this much for a placement,
PLACED_MIN_RISE_M = 0.01  # ... or the pile where it was let go must rise this much


class Phase(enum.Enum):
    STARTING = "starting"
    SENSE = "sense"
    PLAN_DESCEND = "plan_descend"
    DESCEND = "descend"
    GRASP = "grasp"
    LIFT = "lift"
    TRANSFER = "transfer"
    PLACE = "place"
    RELEASE = "release"
    RAISE = "raise"
    RETURN = "return"
    RETREAT = "retreat"
    DONE = "done"
    FAILED = "failed"


class TaskFailed(CellError):
    pass


class ExecutionFailed(TaskFailed):
    """A trajectory did not reach its goal in time (MoveIt's 1.1 x duration + 0.5 s): the
    driver refused it, or something stopped the arm."""


@dataclass(frozen=True)
class TaskSettings:
    mode: str = "async"  # async or sequential
    approach_m: float = 0.08  # pre-pick offset along the face normal [m]
    press_m: float = 0.004  # how far past the face the cup is driven (bellows) [m]
    # A tilted face is approached up to this much closer to vertical than its normal: the lip
    # seals within 15 deg, and a less tilted wrist reaches more of the bin [deg].
    approach_tilt_relief_deg: float = 10.0
    grasp_wait_s: float = 0.3  # longest wait for the seal after contact [s]
    release_wait_s: float = 0.5  # longest wait for the vacuum to drop [s]
    # Of the transfer, before the source view is clear: earlier, the held object still in the
    # source camera's view was seen as one more object in the bin, and picked (no seal).
    sense_after_fraction: float = 0.9
    max_attempts_per_object: int = 3
    empty_detections_to_stop: int = 2
    unpickable_detections_to_stop: int = 3  # looks in a row with objects but no pick
    motion_retries: int = 2  # a refused or late move is planned again from where the arm is
    max_detection_errors: int = 3  # perception errors in a row before the task gives up
    time_limit_s: float = 900.0  # scene time limit [s of sim time]
    plan_timeout_s: float = 10.0
    detect_timeout_s: float = 10.0
    target_rim_z_m: float = 0.17  # world height of the target bin's rim [m]
    place_clearance_m: float = 0.03  # held object's bottom above the rim at release [m]
    largest_extent_m: float = 0.25  # how far a held object no one measured may hang [m]
    target_view_clear_fraction: float = 0.7  # of the return, before the target view is clear


@dataclass
class PickRecord:
    index: int
    object_name: str = ""
    started_s: float = 0.0
    ended_s: float = 0.0
    result: str = ""  # transferred, no_seal, dropped, plan_failed
    phases: list = field(default_factory=list)  # (phase, start_s, end_s)
    waits: list = field(default_factory=list)  # (for what, start_s, end_s)
    ideal_s: float = 0.0  # sum of the planner's time-optimal durations of its motions
    placement: str = ""  # what the target camera saw after the release


class BinTransferProgram:
    def __init__(self, io, settings: TaskSettings):
        self.io = io
        self.settings = settings
        self.phase = Phase.STARTING
        self.picks: list[PickRecord] = []
        self.transferred = 0
        self.failed_attempts = 0
        self.stop_reason = ""
        self.start_s = 0.0  # sim time the run began
        self.motion_intervals: list[tuple[float, float, str]] = []
        self.sensing_intervals: list[tuple[float, float]] = []
        self.planning_intervals: list[tuple[float, float]] = []
        self._placed_area: dict[str, float] = {}  # footprint placed under each target slot
        self._placement_pending = None  # (record, detection key) of the last placement
        self._target_occupied_px: int | None = None
        self._target_heights = None  # HeightGrid of the target bin, from its last look
        self._placed_at = None  # (xy, radius) of the last placement

    # --- small helpers -----------------------------------------------------------------------
    def _enter(self, phase: Phase, record: PickRecord | None = None) -> None:
        now = self.io.now_s()
        if record is not None:
            if record.phases and record.phases[-1][2] is None:
                name, start, _ = record.phases[-1]
                record.phases[-1] = (name, start, now)
            record.phases.append((phase.value, now, None))
        self.phase = phase
        self.io.report_phase(phase.value, self)

    def _close(self, record: PickRecord) -> None:
        now = self.io.now_s()
        if record.phases and record.phases[-1][2] is None:
            name, start, _ = record.phases[-1]
            record.phases[-1] = (name, start, now)
        record.ended_s = now

    def _wait_plan(self, key, record: PickRecord | None, what: str):
        """The planner's answer to ``key``; the arm standing still meanwhile is a wait."""
        started = self.io.now_s()
        result = self.io.wait_plan(key, self.settings.plan_timeout_s)
        ended = self.io.now_s()
        if result.answered_s > 0.0:
            self.planning_intervals.append((result.requested_s, result.answered_s))
        if record is not None and ended - started > 1e-3 and not self.io.arm_moving():
            record.waits.append((f"planning {what}", started, ended))
        return result

    def _execute(self, plan, label: str, record: PickRecord, contact: bool = False):
        started = self.io.now_s()
        try:
            final = self.io.execute(plan, contact) if contact else self.io.execute(plan)
        finally:  # a move that failed still moved (or stood) for that long
            self.motion_intervals.append((started, self.io.now_s(), label))
        record.ideal_s += plan.ideal_duration_s
        return final

    def _execute_into_contact(self, plan, label: str, record: PickRecord) -> np.ndarray:
        """A move that may end on something (the cup on an object, a held object on a pile):
        where the arm comes to rest is its end. Pressed on something that gives way, it may not
        come to rest by the deadline; then where it is, once settled, is the contact."""
        try:
            return self._execute(plan, label, record, contact=True)
        except ExecutionFailed:
            self.io.wait_rest(SETTLE_AFTER_CONTACT_S)
            return self.io.current_q()

    def _execute_replanning(self, plan, replan, label: str, record: PickRecord) -> None:
        """Run ``plan`` (None: plan it now). A move the driver refused, or that did not end
        in time, is planned again from where the arm rests (``replan()`` returns the planner
        key; it sends the task's own fresh joint state as the start, so a planner busy with
        other work does not judge it stale) up to ``motion_retries`` times: near contact an
        arm can creep after a plan was made from its position, and the driver rightly refuses
        a start that far off."""
        for attempt in range(self.settings.motion_retries + 1):
            if plan is None:
                self.io.wait_rest(SETTLE_AFTER_CONTACT_S)
                plan = self._wait_plan(replan(), record, label)
            if plan.failed:  # e.g. the arm crept past the planner's start tolerance: again
                if attempt == self.settings.motion_retries:
                    raise TaskFailed(f"no {label} motion: {plan.reason}")
                plan = None
                continue
            try:
                self._execute(plan, label, record)
                return
            except ExecutionFailed:
                if attempt == self.settings.motion_retries:
                    raise
                plan = None

    def _sense(self, not_before_s: float, bin_name: str = "source"):
        return self.io.request_detection(not_before_s, bin_name)

    def _wait_detection(self, key, record: PickRecord | None):
        started = self.io.now_s()
        detection = self.io.wait_detection(key, self.settings.detect_timeout_s)
        ended = self.io.now_s()
        self.sensing_intervals.append((detection.requested_s, detection.answered_s or ended))
        if record is not None and ended - started > 1e-3 and not self.io.arm_moving():
            record.waits.append(("sensing", started, ended))
        return detection

    # --- the program -------------------------------------------------------------------------
    def run(self) -> str:
        io, settings = self.io, self.settings
        named = io.wait_ready()
        above_source = named["above_source"]
        start_s = self.start_s = io.now_s()
        first = PickRecord(0, started_s=start_s)
        self._enter(Phase.STARTING, first)
        # From where the arm stands (the driver checks it is still there when it runs).
        self._execute_replanning(
            None, lambda: io.plan_joint(io.current_q(), above_source, "start=planned"),
            "to source", first)
        detection_key = self._sense(io.now_s())
        empty_in_a_row = errors_in_a_row = unpickable_in_a_row = 0
        attempts_by_object: dict[str, int] = {}
        index = 0
        planned_descend = None  # (plan key, pick, object) planned ahead in async mode
        while True:
            if io.now_s() - start_s > settings.time_limit_s:
                self.stop_reason = f"scene time limit {settings.time_limit_s:.0f} s"
                break
            index += 1
            record = PickRecord(index, started_s=io.now_s())
            self.picks.append(record)
            self._enter(Phase.SENSE, record)
            if planned_descend is None:
                detection = self._wait_detection(detection_key, record)
                if detection.result == "empty":
                    empty_in_a_row += 1
                    if empty_in_a_row >= settings.empty_detections_to_stop:
                        self.picks.pop()
                        self.stop_reason = "source bin empty"
                        break
                    detection_key = self._sense(io.now_s())
                    self.picks.pop()
                    index -= 1
                    continue
                if detection.result == "error":  # a bad frame: look again, a few times
                    errors_in_a_row += 1
                    if errors_in_a_row > settings.max_detection_errors:
                        raise TaskFailed(f"perception failed {errors_in_a_row} times in a row: "
                                         f"{detection.reason}")
                    detection_key = self._sense(io.now_s())
                    self.picks.pop()
                    index -= 1
                    continue
                empty_in_a_row = errors_in_a_row = 0
                choice = self._choose(detection, attempts_by_object)
                if choice is None:
                    self.picks.pop()
                    unpickable_in_a_row += 1
                    if unpickable_in_a_row < settings.unpickable_detections_to_stop:
                        detection_key = self._sense(io.now_s())  # another frame, another fit
                        index -= 1
                        continue
                    self.stop_reason = (
                        f"nothing pickable left: {detection.reason or detection.result} "
                        f"(not picked: {detection.rejected or 'none'})")
                    break
                unpickable_in_a_row = 0
                pick, seen = choice
                self._enter(Phase.PLAN_DESCEND, record)
                descend_key = self._request_descend(above_source, pick)
            else:
                descend_key, pick, seen = planned_descend
                planned_descend = None
                self._enter(Phase.PLAN_DESCEND, record)
            record.object_name = seen.name if seen else "unknown"
            descend = self._wait_plan(descend_key, record, "descend")
            for turn_deg in (() if not descend.failed else YAW_RETRIES_DEG):
                # The cup is round: the same pick turned about its axis may be reachable
                # where a wrist joint limit stopped the first (a joint 7 near its end).
                pick = self._pick_poses(pick["pose"], turn_deg)
                descend = self._wait_plan(self._request_descend(above_source, pick), record,
                                          "descend")
                if not descend.failed:
                    break
            if descend.failed:
                record.result = "plan_failed"
                attempts_by_object[_key(pick)] = attempts_by_object.get(_key(pick), 0) + 1
                self.failed_attempts += 1
                self._close(record)
                detection_key = self._sense(io.now_s())
                continue
            box = held_box_in_tool(seen, pick["contact"]) if seen else (
                settings.largest_extent_m, settings.largest_extent_m, settings.largest_extent_m)
            held = "box:{:.3f},{:.3f},{:.3f}".format(*box) if seen else "envelope"
            # Ahead of time in both modes: these do not depend on what the cameras see.
            lift_key = io.plan_cartesian(descend.final_q,
                                         [pick["pre"], io.tool_pose(above_source)],
                                         f"held={held};start=planned")
            self._check_placement(wait=False)  # the target's latest heights, if they are in
            place_radius_m = 0.5 * float(np.hypot(box[0], box[1]))
            slot, pile_z_m = self._place_slot(named, place_radius_m)
            if settings.mode == "async":
                transfer_key, place_keys, return_key = self._request_place(
                    above_source, slot, named, held, box[2], pile_z_m)
            self._enter(Phase.DESCEND, record)
            io.set_suction(True)
            at_contact = self._execute_into_contact(descend, "descend", record)
            self._enter(Phase.GRASP, record)
            sealed = io.wait_vacuum(True, settings.grasp_wait_s)
            lift = self._wait_plan(lift_key, record, "lift")
            if float(np.max(np.abs(at_contact - descend.final_q))) > CONTACT_REPLAN_RAD:
                # The object stopped the cup short of the planned contact: lift from there.
                lift = self._wait_plan(io.plan_cartesian(
                    io.current_q(), [pick["pre"], io.tool_pose(above_source)],
                    f"held={held};start=planned"), record, "lift")
            if lift.failed:  # lift without the held body: the check is then the arm's only
                lift = self._wait_plan(io.plan_cartesian(
                    io.current_q(), [pick["pre"], io.tool_pose(above_source)],
                    "start=planned"), record, "lift")
            if not sealed:
                self._enter(Phase.RETREAT, record)
                io.set_suction(False)
                if not lift.failed:
                    self._execute(lift, "retreat", record)
                record.result = "no_seal"
                self.failed_attempts += 1
                attempts_by_object[_key(pick)] = attempts_by_object.get(_key(pick), 0) + 1
                self._close(record)
                detection_key = self._sense(io.now_s())
                continue
            self._enter(Phase.LIFT, record)
            if lift.failed:
                raise TaskFailed(f"cannot lift out of the source bin: {lift.reason}")
            self._execute_replanning(lift, lambda pre=pick["pre"]: io.plan_cartesian(
                io.current_q(), [pre, io.tool_pose(above_source)], "start=planned"),
                "lift", record)
            if settings.mode != "async":
                transfer_key, place_keys, return_key = self._request_place(
                    above_source, slot, named, held, box[2], pile_z_m)
            transfer = self._wait_plan(transfer_key, record, "transfer")
            if transfer.failed:
                raise TaskFailed(f"no transfer motion: {transfer.reason}")
            self._enter(Phase.TRANSFER, record)
            sense_at = io.now_s() + settings.sense_after_fraction * transfer.duration_s
            if settings.mode == "async":
                self._execute_and_sense(transfer, "transfer", record, sense_at)
                detection_key = self._pending_detection
            else:
                self._execute(transfer, "transfer", record)
            for place_key in place_keys:  # just above the pile, else just above the rim
                place = self._wait_plan(place_key, record, "place")
                if not place.failed:
                    break
            raise_key = None
            if not place.failed:  # lowered: a short drop stays in the bin
                raise_key = io.plan_cartesian(place.final_q, [io.tool_pose(named[slot])],
                                              "start=planned")
                self._enter(Phase.PLACE, record)
                # Into contact: the pile in the target bin may stand higher than the rim (the
                # planner does not know it); where it stops the object, the object is placed,
                # and the rise is planned from where the arm rests once it has let go.
                at_place = self._execute_into_contact(place, "place", record)
                if float(np.max(np.abs(at_place - place.final_q))) > CONTACT_REPLAN_RAD:
                    raise_key = None
            self._enter(Phase.RELEASE, record)
            still_held = io.vacuum()
            io.set_suction(False)
            io.wait_vacuum(False, settings.release_wait_s)
            if still_held:
                record.result = "transferred"
                self.transferred += 1
                self._placed_area[slot] = self._placed_area.get(slot, 0.0) + (
                    float(np.prod(seen.size_m[:2])) if seen else 0.01)
            else:
                record.result = "dropped"
                self.failed_attempts += 1
            if not place.failed:
                self._enter(Phase.RAISE, record)
                over_slot = io.tool_pose(named[slot])
                self._execute_replanning(
                    None if raise_key is None else self._wait_plan(raise_key, record, "raise"),
                    lambda over=over_slot: io.plan_cartesian(
                        io.current_q(), [over], "start=planned"), "raise", record)
            back = self._wait_plan(return_key, record, "return")
            if back.failed:
                raise TaskFailed(f"no return motion: {back.reason}")
            self._enter(Phase.RETURN, record)
            if record.result == "transferred":  # the target camera looks once the arm is away
                self._check_placement()
                self._placement_pending = (record, self._sense(
                    io.now_s() + settings.target_view_clear_fraction * back.duration_s,
                    "target"))
                self._placed_at = (io.tool_pose(named[slot])[:2, 3], place_radius_m)
            if settings.mode == "async":
                planned_descend = self._return_and_plan_next(back, record, detection_key,
                                                             attempts_by_object, above_source)
                if planned_descend == "empty" or planned_descend == "nothing":
                    detection_key = self._sense(io.now_s())
                    planned_descend = None
            else:
                self._execute(back, "return", record)
                detection_key = self._sense(io.now_s())
            self._close(record)
        self._check_placement()
        self._enter(Phase.DONE)
        return self.stop_reason

    def _check_placement(self, wait: bool = True) -> None:
        """The last placement, as the target camera saw it after the arm left: verified when
        the bin's occupied pixels grew (an object came to rest in it); its height grid is where
        the next object goes. Read a cycle later (``wait`` False: only if it is in), so the
        check never holds the arm."""
        if self._placement_pending is None:
            return
        record, key = self._placement_pending
        if not wait and not self.io.detection_ready(key):
            return
        self._placement_pending = None
        seen = self.io.wait_detection(key, self.settings.detect_timeout_s)
        if seen.result == "error":
            record.placement = f"not checked: {seen.reason}"
            return
        before_px, before_heights = self._target_occupied_px, self._target_heights
        self._target_occupied_px = seen.occupied_px
        if seen.heights is not None:
            self._target_heights = seen.heights
        # Where it was let go the pile rose, or the bin shows more of something than before.
        rose = False
        if seen.heights is not None and before_heights is not None and self._placed_at:
            xy, radius = self._placed_at
            floor = 0.0  # unseen cells: nothing known to stand there
            rose = seen.heights.highest_under(xy, radius, floor) > \
                before_heights.highest_under(xy, radius, floor) + PLACED_MIN_RISE_M
        grew = before_px is not None and seen.occupied_px > before_px + PLACED_MIN_PX
        record.placement = "verified" if rose or grew else (
            f"not seen: target occupied {before_px} -> {seen.occupied_px} px, no rise where "
            "it was let go")

    # --- overlap ----------------------------------------------------------------------------
    def _execute_and_sense(self, plan, label, record, sense_at_s: float) -> None:
        """Run ``plan``; once the arm is ``sense_after_fraction`` through it, ask the cameras."""
        started = self.io.now_s()
        self.io.start(plan)
        self.io.wait_until(sense_at_s)
        self._pending_detection = self._sense(self.io.now_s())
        self.io.wait_arrival(plan)
        self.motion_intervals.append((started, self.io.now_s(), label))
        record.ideal_s += plan.ideal_duration_s

    def _return_and_plan_next(self, back, record, detection_key, attempts_by_object,
                              above_source):
        """Start the return; meanwhile take the detection and plan the next descend."""
        io = self.io
        started = io.now_s()
        io.start(back)
        detection = self._wait_detection(detection_key, None)  # the arm moves meanwhile
        ahead = None
        if detection.result == "ok":
            choice = self._choose(detection, attempts_by_object)
            if choice is not None:
                pick, seen = choice
                ahead = (self._request_descend(above_source, pick), pick, seen)
            else:
                ahead = "nothing"
        else:
            ahead = "empty"
        io.wait_arrival(back)
        self.motion_intervals.append((started, io.now_s(), "return"))
        record.ideal_s += back.ideal_duration_s
        return ahead

    # --- placing ----------------------------------------------------------------------------
    def _place_slot(self, named, radius_m: float) -> tuple[str, float | None]:
        """The target configuration (centre or a quadrant) where the pile under an object of
        ``radius_m`` is lowest, as the target camera last saw it (with the pile's height; the
        least footprint placed there when it has not looked yet)."""
        slots = sorted(n for n in named if n.startswith("above_target"))
        heights = self._target_heights
        if heights is None:
            return min(slots, key=lambda n: self._placed_area.get(n, 0.0)), None
        rim = self.settings.target_rim_z_m
        pile = {n: heights.highest_under(self.io.tool_pose(named[n])[:2, 3], radius_m, rim)
                for n in slots}
        slot = min(slots, key=lambda n: (round(pile[n], 2), self._placed_area.get(n, 0.0)))
        return slot, pile[slot]

    def _request_place(self, above_source, slot, named, held, height_m, pile_z_m):
        """Transfer to ``slot``, the lowerings there (the object's bottom just above the pile,
        and, in case that is refused, just above the rim) and the return (planner keys)."""
        io, settings = self.io, self.settings
        over_slot = io.tool_pose(named[slot])
        bottoms = [settings.target_rim_z_m + settings.place_clearance_m]
        if pile_z_m is not None and pile_z_m + PILE_CLEARANCE_M < bottoms[0] - 0.01:
            bottoms.insert(0, pile_z_m + PILE_CLEARANCE_M)
        place_keys = []
        for bottom_z in bottoms:
            low = over_slot.copy()
            low[2, 3] = min(over_slot[2, 3], bottom_z + height_m)
            place_keys.append(io.plan_cartesian(named[slot], [low],
                                                f"held={held};start=planned"))
        transfer_key = io.plan_joint(above_source, named[slot], "held=envelope;start=planned")
        return_key = io.plan_joint(named[slot], above_source, "start=planned")
        return transfer_key, place_keys, return_key

    # --- choices ----------------------------------------------------------------------------
    def _choose(self, detection, attempts_by_object):
        """Perception's best pick that has not failed too often, with the object it is on."""
        for pick_pose in detection.picks:
            if attempts_by_object.get(_key_pose(pick_pose), 0) >= \
                    self.settings.max_attempts_per_object:
                continue
            seen = object_at(pick_pose, detection.objects)
            return self._pick_poses(pick_pose), seen
        return None

    def _pick_poses(self, pick_pose_world, turn_deg: float = 0.0):
        current = self.io.tool_pose(self.io.named()["above_source"])
        upright = toward_vertical(pick_pose_world, self.settings.approach_tilt_relief_deg)
        contact = turned_about_z(keep_yaw(upright, current), np.radians(turn_deg))
        return {"pose": pick_pose_world,
                "contact": along_tool_z(contact, self.settings.press_m),
                "pre": along_tool_z(contact, -self.settings.approach_m)}

    def _request_descend(self, above_source, pick):
        return self.io.plan_cartesian(above_source, [pick["pre"], pick["contact"]],
                                      "start=planned")


def _key_pose(pose_world: np.ndarray) -> str:
    """Picks within 2 cm count as the same object for the attempt limit."""
    x, y, z = (math.floor(v / 0.02) for v in pose_world[:3, 3])
    return f"{x},{y},{z}"


def _key(pick) -> str:
    return _key_pose(pick["pose"])
