"""The bin-transfer task program: every phase and transition of a pick cycle, in one place.

No rclpy here: the program runs on its own thread and talks to the cell through ``CellIo``
(the node implements it over topics; tests can fake it). Every wait has a deadline. A cycle:

    SENSE ─> PLAN_DESCEND ─> DESCEND (suction on) ─> GRASP? ──no──> RETREAT ─> SENSE
                                                       │yes
    RETURN <─ RAISE <─ RELEASE (suction off) <─ PLACE <─ TRANSFER <─ LIFT

    SENSE, objects seen but none pickable three looks in a row ─> STIR (a slow push through
    the clutter, at most max_stirs times a run) ─> SENSE; after that the run stops.

Async mode (the warehouse pipeline's overlap): the transfer, placing and return motions are
requested while the arm descends; once the arm carrying object k is well out of the source
camera's view (most of the way through the transfer), the source bin is sensed and object
k+1's descend is planned from the above-source configuration, so both are ready when the arm
comes back. The target camera's look after each placement is read a cycle later: it verifies
that placement and says where the next object goes.
Sequential mode (the baseline): sense, then plan, then move, nothing overlapped with motion.
The arm stands while each plan it runs is made, and only the plans it needs are asked for: the
lift once the grasp is decided, from where the cup stopped; the transfer and the first lowering
before the transfer; another lowering only where that one was refused; the raise once the
object is let go; the return only where no approach from over the target is taken. It stands
too while each camera's look is processed (the target's, where it is asked for). Everything
else is the same. Every pick records when the arm moved and when it waited, and for what.
"""

from __future__ import annotations

import enum
import functools
import itertools
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from cell_core.errors import CellError
from cell_core.msg_to_numpy import time_to_seconds
from cell_core.poses import tilt_from_down_deg
from cell_core.robot_model import CUP_LINK_SUFFIX, EXTRUSION_LINK_SUFFIX
from task_node.attempts import AttemptCounts
from task_node.camera_view import clear_from_s
from task_node.grasp import (
    along_tool_z,
    carry_speed,
    centre_in_tool,
    footprint_in_tool,
    held_box_in_tool,
    keep_yaw,
    largest_footprint_m,
    moved_m,
    object_at,
    resting_on,
    shifted_from_walls,
    still_load_n,
    tilted_from_walls,
    top_z_m,
    toward_vertical,
    turned_about_z,
    world_up_in_tool,
)
from task_node.placement import (
    LetGo,
    PlaceChoice,
    choose_place,
    footprint_axis_world,
    straight_down_from_z,
)
from task_node.reach import WristReach
from task_node.wall_clearance import ToolWallClearance

CONTACT_REPLAN_RAD = 0.008  # stopped this far from the planned contact: plan the lift again
PASSES_WITHIN_M = 0.002  # a planned path passes a pose this near it [m]
# The lift is also planned ahead from this far before the descend's end, along the tool's
# axis (the 4 mm press and 4 mm more): with the one from the end, the cup may stop anywhere
# from 4 mm past the end to 12 mm short of it and lift at once [m].
LIFT_ALSO_FROM_M = 0.008
# How long into the descend the first lift's answer is waited for before the ones without the
# held body are asked for where it was refused (the planner refuses a lift in ~30 ms) [1].
LIFT_VERDICT_SHARE = 0.4
LIFT_VERDICT_POLL_S = 0.02  # [s]
# A pick whose wrist centre lies up to this far outside the arm's reach is still asked for:
# on 200 random tilted faces the planner planned none beyond 0, and every refusal but two lay
# beyond 5 mm (task_node/reach.py) [m].
REACH_DOUBT_M = 0.005
# Another seen object lies on a pick's object where its centre is over that object's box grown
# by RESTING_GROWN_M, no higher above its top than its own half extent plus RESTING_GAP_M
# (grasp.resting_on): that pick is taken after one on an object nothing lies on [m].
RESTING_GROWN_M = 0.01
RESTING_GAP_M = 0.02
# After a stir, the failed attempts of the objects this near the line it pushed along are
# forgotten (the push moved them, or what they leaned on); the others stay where they failed,
# and keep their counts. Forgetting every count, a soap bar the cup could not seal on where it
# lay was tried again after each stir, 12 times (seed 1036 of the soak at d5661b1) [m].
STIR_MOVES_WITHIN_M = 0.10
STIR_ENTRY_ABOVE_M = 0.15  # a push starts and ends this far above its height, where it plans [m]
STIR_SIDE_INWARD_M = 0.015  # a push along a wall runs this much nearer the bin's centre [m]
# A push runs at least this far past the object's centre, else it is not asked for (push_inside)
STIR_MIN_AHEAD_M = 0.02
# ... and keeps this much more than the tool's radius and the planner's padding from the walls
STIR_WALL_MARGIN_M = 0.004
SETTLE_AFTER_CONTACT_S = 0.5  # longest wait for the arm to come to rest before replanning
# In a collision reason: the tool's extrusion, or its cup (cell_core.robot_model's link names)
EXTRUSION_MARK, CUP_MARK = EXTRUSION_LINK_SUFFIX, CUP_LINK_SUFFIX
UNREACHABLE = "Cartesian path achieved"  # the planner's reason: the line is blocked or unreachable
OUT_OF_REACH = "IK did not converge"  # ... and where IK found no pose on it (a joint limit)
JOINT_JUMP = "joint jump"  # ... or where its IK jumped (a singularity or a joint limit)
# Where the face approached closer to vertical (reach_tilt_reliefs_deg) is asked for: out of
# reach, a jump (the same joint limit, met a step earlier), the tool's extrusion or its cup
# against a wall (leaning less toward it). Until 03a7368 the cup was left out by mistake (the
# mark was "_tool_", which iiwa_suction_cup lacks): 11 of the 31 descends a 600-pick soak
# refused were the cup against the source wall, each asked for once. Offline, on 300 random
# tilted faces over the source bin, 13 deg planned 19 of the 30 out of reach and 6 of the 8
# collisions (cup and extrusion); of a soak's 22 lines refused for out of reach or a jump,
# replayed by IK alone, 17.
RELIEF_HELPS = (OUT_OF_REACH, JOINT_JUMP, EXTRUSION_MARK, CUP_MARK)
SOURCE_WALL_MARK = "- source_bin"  # ... cup or extrusion against the source bin (a collision)
WALL_SHIFT_MIN_M = 0.002  # a pick moved less than this along its face is not asked for again
# A placed object's bottom this far above the pile under it: the lowering runs at full speed,
# and a pile higher than seen by more than this is hit at up to 1 m/s, which sent lying cans
# out of the bin (4 cm: a drop that keeps them in).
PILE_CLEARANCE_M = 0.04
PLACED_MIN_PX = 15  # the target bin's occupied pixels must grow this much for a placement,
PLACED_MIN_RISE_M = 0.01  # ... or the pile where it was let go must rise this much
ALREADY_THERE_RAD = 1e-3  # a start this close to above_source needs no move there (a restart)
FRAME_WAIT_S = 1.0  # longest wait at the start for the source camera's frame [s]
VIEW_SAMPLES = 40  # points of a transfer checked for the source camera's view
VIEW_MARGIN_S = 0.05  # after the last sample in view: the arm lags its trajectory a little [s]
# A move into contact whose tool went less than this from where it stood was not run (the
# driver refused its start); no such move starts closer than this to what it stops on [m].
NOT_RUN_M = 0.003
# A cup without a seal this near its descend's end goes on along its axis (_seek); a step
# that ends farther than this from its goal met something [m]
SEEK_AT_END_M = 0.002
POSTURE_RAD = 0.003  # a move planned to end this close to a named configuration ends on it
# (a lift along the line it came down ends within 0.0005 rad; the driver allows 0.01)
PUT_BACK_SPEED = 0.3  # of the joint limits: lowering an object nobody measured into contact
RISE_FIRST_BELOW_M = 0.02  # holding at a restart with the cup this far below above_source:
# rise straight up before the move that carries the held envelope
# A descend that starts this near above_source switches the suction on at its start; one from
# farther (an approach from over the target slot) once it is half as far from there [m].
SUCTION_ON_NEAR_M = 0.05


class _NotLowered:
    """The place plan where nothing is left to lower (the object was lost in transit)."""
    failed = True
    reason = "nothing held: the vacuum was lost during the transfer"


NOTHING_TO_LOWER = _NotLowered()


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
    STIR = "stir"
    DONE = "done"
    FAILED = "failed"


class TaskFailed(CellError):
    pass


class FailedPush(NamedTuple):
    """A stir with no push to ask the planner for: why, as a refused plan says it."""

    reason: str
    failed: bool = True


class ExecutionFailed(TaskFailed):
    """A trajectory did not reach its goal in time (MoveIt's 1.1 x duration + 0.5 s): the
    driver refused it, or something stopped the arm."""


class MoveNotRun(ExecutionFailed):
    """A move into contact the driver did not run, planned again from where the arm stood as
    often as ``motion_retries`` allows: the arm is where it was before it."""


@dataclass(frozen=True)
class TaskSettings:
    mode: str = "async"  # async or sequential
    approach_m: float = 0.08  # pre-pick offset along the face normal [m]
    press_m: float = 0.004  # how far past the face the cup is driven (bellows) [m]
    # A tilted face is approached up to this much closer to vertical than its normal: the lip
    # seals within 15 deg, and a less tilted wrist reaches more of the bin. 7 leaves 8 deg for
    # the error of the face's normal; at 10, the soak's suctions without a seal were mostly on
    # surfaces 15.4-16.6 deg from the cup, relief and a 5-7 deg error added up [deg].
    approach_tilt_relief_deg: float = 7.0
    # ... and up to each of these in turn where that approach was refused (out of reach, a
    # joint jump, the extrusion against a wall: RELIEF_HELPS), the first that plans taken: 13 is
    # the seal's 15 deg less 2 for the error of the face's normal, and in the 300-pick soak
    # at 9f2d9df 3 of the 12 descends planned at 13 found no seal, their faces 15.9-19.6 deg
    # from the cup; 10 leaves 5. Offline (300 random tilted faces over the source bin, 30 out
    # of reach and 8 collisions of cup or extrusion at 7 deg), 10 planned 18 of the 25 that
    # 13 did [deg].
    reach_tilt_reliefs_deg: tuple[float, ...] = (10.0, 13.0)
    # A lip centre this near a wall of the source bin, on a face within wall_tilt_level_deg of
    # level: the tool leans wall_tilt_deg away from that wall (grasp.tilted_from_walls). Upright,
    # the planner found no descend nearer than 22 mm; leaning 12 deg, down to 17.5 mm [m, deg].
    wall_tilt_within_m: float = 0.023
    wall_tilt_deg: float = 12.0
    wall_tilt_level_deg: float = 3.0
    # A descend refused for the cup or its extrusion against the source bin's wall is asked
    # for again with the pick moved along its face away from each wall within
    # wall_shift_within_m, as far as the lip stays wall_shift_margin_m inside the seen face,
    # at most wall_shift_max_m (grasp.shifted_from_walls); then the reliefs on that pick. In
    # the 600-pick soak at 58f14db, 5 of the 9 refused descends were the cup or the
    # extrusion within the planner's 3 mm padding of the source wall, with the reliefs tried
    # (a can leaning on the wall, cubes against it) [m].
    wall_shift_within_m: float = 0.08
    wall_shift_margin_m: float = 0.005
    wall_shift_max_m: float = 0.03
    # A descend refused as out of reach or for a joint jump, the other posture refused too,
    # is asked for with the approach along the cup's axis this short (at the usual relief,
    # then after each relief refused so): the pre pose nearer the face. Replanned offline
    # from the 26 descends refused so in the planner logs of the 1000-pick soaks at a3c05ba
    # and 78821b4 (their starts and poses as logged): 30 mm planned 13 at the usual relief,
    # where the reliefs alone planned 20 (7 of them at 13 deg, where the seal is least sure)
    # and 5 not at all; with 30 mm after each relief too, 3 were left unplanned [m].
    short_approach_m: float = 0.03
    # The planner's Cartesian padding (its cartesian_padding_m): a pick whose tool comes
    # nearer the source bin's walls along its approach, at every pose _descend_again would
    # ask for, is not asked for while a stir is left (task_node/wall_clearance.py) [m].
    wall_padding_m: float = 0.003
    grasp_wait_s: float = 0.3  # longest wait for the seal after contact [s]
    tool_radius_m: float = 0.018  # the tool's widest radius about its axis (the extrusion) [m]
    # A cup at the end of its descend without a seal goes on along its axis, seek_step_m at a
    # time, at most seek_m in all, until it seals or something stops it: a guarded move, as a
    # suction cell's pick ends on a real arm. Each step is the bellows' reach to a surface
    # (compliance_m) and the press past it: a seal that forms in a step leaves the lip pressed
    # as far as the usual descend does. In the four 1000-pick soaks before it, 7 of the 25
    # suctions without a seal had no lip ray on an object; in 6 an object lay 9-63 mm farther
    # on along the axis than the look had put its face (seed 1075's jar, 42 mm, in every
    # soak) [m].
    seek_m: float = 0.06
    seek_step_m: float = 0.012
    seek_speed: float = 0.2  # of the joint limits: into an object of unknown height
    seek_wait_s: float = 0.1  # longest wait for the seal after each step [s]
    release_wait_s: float = 0.5  # longest wait for the vacuum to drop [s]
    max_attempts_per_object: int = 3
    empty_detections_to_stop: int = 2
    unpickable_detections_to_stop: int = 3  # looks in a row with objects but no pick
    max_stirs: int = 3  # recovery pushes through the clutter before a run gives up
    stir_speed: float = 0.15  # of the joint limits: a push, not a throw
    stir_half_length_m: float = 0.08  # the push runs this far either side of the object
    stir_depth_m: float = 0.02  # below the object's centre height [m]
    motion_retries: int = 2  # a refused or late move is planned again from where the arm is
    max_detection_errors: int = 3  # perception errors in a row before the task gives up
    time_limit_s: float = 900.0  # scene time limit [s of sim time]
    plan_timeout_s: float = 10.0
    detect_timeout_s: float = 10.0
    target_rim_z_m: float = 0.17  # world height of the target bin's rim [m]
    # The target bin's smallest inner length and width (nominal less the scene spread) [m]:
    # placements keep inside it until perception has measured the bin
    target_inner_size_m: tuple[float, float] = (0.41, 0.29)
    place_wall_margin_m: float = 0.02  # a placed footprint's clearance from the walls [m]
    # ... where the object will stand above the rim, if any spot allows it [m]
    place_high_wall_margin_m: float = 0.06
    # Farthest a placement lies from the slot it is lowered from: the whole bin from its centre
    # (a library of one slot per bin, as the tests build; at 12 cm, placements there were kept
    # to the middle, piled up above the rim and fell off). A spot inside the walls is reached on
    # a straight diagonal that stays inside them; the nearest slot is taken [m].
    place_reach_m: float = 0.25
    place_clearance_m: float = 0.03  # held object's bottom above the rim at release [m]
    largest_extent_m: float = 0.25  # how far a held object no one measured may hang [m]
    # Lift, transfer and lowering of a held object at the share of the joint limits that keeps
    # the cup's peak load at its holding force (grasp.carry_speed: its weight, and the shear
    # and peel moment the tool's acceleration adds about the lip). Before, only objects
    # heavier than 12 % of the holding force went at half speed: a shoe box, torn off at full
    # speed by the peel moment; a cereal box held by its end face (its centre 10 cm under the
    # cup) went at full speed and was torn off too. The full-speed peak acceleration is fitted,
    # not measured: the value at which a shoe box held at its face centre gets half speed,
    # which held it in every bench run; the slowest share bounds what an off-centre pick costs.
    full_speed_acceleration_m_s2: float = 21.0
    # A held object's bottom clears every other object seen in the source bin by this much
    # where the lift ends (it is raised above the source bin where it must be) [m].
    lift_clearance_m: float = 0.03
    max_lift_raise_m: float = 0.12  # no higher than this above it (a misfit's top) [m]
    slowest_carry_speed: float = 0.3
    cup_radius_m: float = 0.015
    cup_shear_friction: float = 0.5
    cup_holding_force_n: float = 40.0
    # A pick where the object, held still, would put more than this share of the holding force
    # on the cup (grasp.still_load_n, at the cup's attitude there) is not taken: the cup
    # cannot carry it, and lifting it only drops it. A shoe box standing tilted 30 deg against
    # a wall, sealed on its end face, loads the cup with 43 N at rest; the soak dropped one
    # such six times in a row. The pick waits for the pile to change (a stir moves it) [1].
    max_still_load_share: float = 0.75
    object_masses_kg: tuple[tuple[str, float], ...] = ()  # the catalogue's (name, mass)
    # Where each bin's inside surely is, whatever the scene's spread: (name, centre x, centre y,
    # yaw [rad], half length, half width, rim z) [m]. A restarted task node that finds the cup
    # in one, holding an object, no higher than place_clearance_m above its rim, lets go there.
    bin_insides: tuple[tuple[str, float, float, float, float, float, float], ...] = ()
    target_view_clear_fraction: float = 0.7  # of the return, before the target view is clear
    # The next pick's approach straight from over the target slot, where the arm has let go:
    # a joint move to just above the pick (the tool never lower than that point on the way),
    # planned once the source camera's look is in; otherwise back over the source bin, and
    # down from there. It saves the stop over the source bin and most of the way down.
    approach_from_target: bool = True
    # That point clears the top of every object seen in the source bin by this much [m].
    approach_clearance_m: float = 0.05
    # Async, that approach is planned on the look taken during the transfer, about 1 s after
    # the lift, while what the lift disturbed may still be moving: a tea box seen on the pile
    # lay 100 mm lower when the cup came (seed 1037), a jar 44 mm; 9 of the 11 picks without a
    # seal in the 1000-pick soak at a3c05ba were such approaches. A second look is asked for
    # once the first is in (the arm still over the target); the approach is taken only where it
    # sees the object's centre within approach_moved_m of where the first saw it, otherwise
    # the arm goes back over the source bin and looks again from there. Over 48 such pairs of
    # looks (seeds 1036-1040), objects that lay still were seen 0.1-3.7 mm apart; a lying can
    # 5 mm off its top line leaves part of the lip off it. A check that says moved costs a
    # return (about 2 s), one that misses, an attempt. 0: no second look [m].
    approach_moved_m: float = 0.006
    # The approach and the lift do not stop just above the pick: the planner rounds that
    # corner (blend_m), the tool at most this far [m] off it, well within the clearances
    # above (what lies around is at least approach_clearance_m below that point). 0: at rest.
    corner_blend_m: float = 0.02


class PlannedPick(NamedTuple):
    """A pick whose descend (or approach from over the target slot) was asked for ahead:
    ``plan``, the planner's key for it (or, once taken, the plan itself), the pick's poses,
    the object and the look it was chosen on, and the key of a later look it is checked
    against before an approach from over the target (None: none asked for)."""

    plan: object
    pick: dict
    seen: object
    detection: object
    check_key: str | None = None


@dataclass
class PickRecord:
    index: int
    object_name: str = ""
    started_s: float = 0.0
    ended_s: float = 0.0
    result: str = ""  # transferred, no_seal, dropped, plan_failed, not_run
    phases: list = field(default_factory=list)  # (phase, start_s, end_s)
    waits: list = field(default_factory=list)  # (for what, start_s, end_s)
    ideal_s: float = 0.0  # sum of the planner's time-optimal durations of its motions
    placement: str = ""  # what the target camera saw after the release
    place_spot: str = ""  # where it was to go: slot, tool x y and the support there [m]
    carry_speed: float = 1.0  # share of the joint limits it was lifted, carried and lowered at
    lift_raise_m: float = 0.0  # how much higher than above the source bin its lift ended [m]
    descend_from: str = ""  # named configuration its descend started at
    # which retry planned its descend after the first was refused (_descend_again): "other
    # posture" or "reach relief <deg> deg"; "" where the first was planned
    descend_retry: str = ""
    # the next pick's approach from over this one's slot: how far the later look saw its object
    # from where the look it was planned on saw it ("4.2 mm", "gone"), or why not checked
    next_approach_check: str = ""
    target_heights: str = ""  # the target camera's height grid after it (HeightGrid.encode)
    note: str = ""  # why a pick could not be planned, or a recovery did not happen

    def add_note(self, text: str) -> None:
        self.note = f"{self.note}; {text}" if self.note else text


class BinTransferProgram:
    def __init__(self, io, settings: TaskSettings, reach: WristReach | None = None,
                 walls: ToolWallClearance | None = None):
        self.io = io
        self.settings = settings
        # Where the arm can put its wrist (task_node/reach.py): a pick out of it at every
        # approach tilt is put off while a stir is left; None: every pick goes to the planner.
        self.reach = reach
        # The tool's clearance to the source bin's walls (task_node/wall_clearance.py): a pick
        # whose approach comes within the planner's padding of them at every pose the task
        # would ask for is put off while a stir is left; None: the planner is asked.
        self.walls = walls
        self.phase = Phase.STARTING
        self.picks: list[PickRecord] = []
        self.transferred = 0
        self.failed_attempts = 0
        # picks left out because the cup could not carry the object held so (max_still_load_share)
        self.unholdable_picks: list[dict] = []
        self.out_of_reach_put_off = 0  # picks not asked for: out of reach (_beyond_reach_m)
        # picks not asked for: the tool against the source wall (_wall_clearance_m)
        self.against_wall_put_off = 0
        # looks whose pick was put after one on an object that another lies on (_choose)
        self.put_after_resting = 0
        # looks whose every pick had another object lying on it: put off for a stir (_choose)
        self.under_resting_put_off = 0
        self.same_unsealed_left = 0  # picks left out: the same as one that found no seal
        self.seeks = 0  # descends that ended without a seal and went on along the axis (_seek)
        self.sealed_by_seek = 0  # ... and found the seal on the way
        # approaches from over the target not taken: a later look saw their object moved
        self.approaches_moved = 0
        self.stuck_last_look: list = []  # objects the last look left out (the stir's targets)
        # the picks of the last look the task itself left out, and why (for the stop reason)
        self.left_out_last_look: list[str] = []
        self.stop_reason = ""
        self.put_back_at_start = ""  # held an object at start: how it was put back, and where
        self.stir_records: list[PickRecord] = []  # recovery pushes through the clutter
        self.start_s = 0.0  # sim time the run began
        self.motion_intervals: list[tuple[float, float, str]] = []
        # Per transfer: sim time from the start call (settling onto its first point, sending)
        # to the driver's start, as the joint states show it: the look during the transfer is
        # timed from that start, and was, before, from the call
        self.start_lags_s: list[float] = []
        self.sensing_intervals: list[tuple[float, float]] = []
        # Per detection read: (request's sim time, sim time of the frame used or None, result,
        # sim time its answer arrived or None, and perception's wall ms waiting for the frame,
        # queued and computing, each None where not said)
        self.detections: list[tuple] = []
        self.planning_intervals: list[tuple[float, float]] = []
        self._placed_area: dict[str, float] = {}  # footprint placed under each target slot
        self._unseen_placements: list[LetGo] = []  # the target camera has not seen them yet
        self._placement_pending = None  # (record, detection key) of the last placement
        self._target_occupied_px: int | None = None
        self._target_heights = None  # HeightGrid of the target bin, from its last look
        self._placed_at = None  # (xy, radius) of the last placement
        self._target_look_due = None  # (record, spot, radius): a look not asked for yet
        self._first_target_look = None  # the record the target's first look is asked for in
        self._carried_waits: list = []  # waits of no pick yet (the start, a look without one)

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
        if self._target_look_due is not None and phase in (Phase.LIFT, Phase.RETREAT):
            due, self._target_look_due = self._target_look_due, None
            self._look_at_target(*due, leave_s=0.0)
            if self.settings.mode != "async":  # sense, plan, move: before the arm moves on
                self._wait_target_look(record)

    def _wait_answered(self, keys, record: PickRecord, what: str) -> None:
        """Sequential mode's plan-then-move: the arm stands until the planner has answered
        every one of ``keys`` (taken later, by ``_wait_plan``), at most plan_timeout_s; the
        wait is recorded as planning ``what``."""
        io = self.io
        started = io.now_s()
        deadline_s = started + self.settings.plan_timeout_s
        while any(io.plan_outcome(key) is None for key in keys) and io.now_s() < deadline_s:
            io.wait_until(min(io.now_s() + LIFT_VERDICT_POLL_S, deadline_s))
        self._record_wait(record, f"planning {what}", started)

    def _wait_target_look(self, record: PickRecord | None) -> None:
        """Sequential mode: the target camera's look at the last placement, waited for with
        the arm standing (async mode reads it a cycle later, without waiting)."""
        if self._placement_pending is None:
            return
        started = self.io.now_s()
        self._check_placement()
        self._record_wait(record, "sensing target", started)

    def _record_wait(self, record: PickRecord | None, what: str, started_s: float) -> None:
        """The arm stood still from ``started_s`` until now waiting for ``what``: recorded in
        ``record`` (not when it took no time, or the arm moved meanwhile)."""
        ended = self.io.now_s()
        if record is not None and ended - started_s > 1e-3 and not self.io.arm_moving():
            record.waits.append((what, started_s, ended))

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
        if result.answered_s > 0.0:
            self.planning_intervals.append((result.requested_s, result.answered_s))
        self._record_wait(record, f"planning {what}", started)
        return result

    def _execute(self, plan, label: str, record: PickRecord, contact: bool = False):
        started = self.io.now_s()
        try:
            final = self.io.execute(plan, contact) if contact else self.io.execute(plan)
        finally:  # a move that failed still moved (or stood) for that long
            self.motion_intervals.append((started, self.io.now_s(), label))
        record.ideal_s += plan.ideal_duration_s
        return final

    def _execute_into_contact(self, plan, label: str, record: PickRecord,
                              meanwhile=None) -> np.ndarray:
        """A move that may end on something (the cup on an object, a held object on a pile):
        where the arm comes to rest is its end. Pressed on something that gives way, it may not
        come to rest by the deadline; then where it is, once settled, is the contact.
        ``meanwhile()`` runs once the move is under way.

        A move the driver did not run (its start refused: the arm stands where it stood)
        stopped on nothing. It is planned again from where the arm rests, up to
        ``motion_retries`` times, and ``MoveNotRun`` is raised after that. Taken for a contact,
        a refused descend was grasped 0.26-0.44 m above its pick, 22 times in the 1000-pick
        soak at cd34cfe, and the lift planned from there started the next refusal."""
        from_xyz = self.io.tool_pose(self.io.current_q())[:3, 3]
        for attempt in range(self.settings.motion_retries + 1):
            at_q = self._run_into_contact(plan, label, record, meanwhile)
            if not self._not_run(plan, from_xyz, at_q):
                return at_q
            meanwhile = None  # it ran once: what it does is under way
            reason = "its start was refused"
            if attempt < self.settings.motion_retries and getattr(plan, "request", ()):
                again = self._wait_plan(self._ask_again_from_rest(plan), record, label)
                if not again.failed:
                    plan = again
                    continue
                reason = f"it could not be planned again from where the arm stood: " \
                    f"{again.reason}"
            raise MoveNotRun(f"the driver did not run the {label} ({reason}, "
                             f"{attempt + 1} times)")
        raise AssertionError("unreachable")

    def _run_into_contact(self, plan, label: str, record: PickRecord, meanwhile) -> np.ndarray:
        try:
            if meanwhile is None:
                return self._execute(plan, label, record, contact=True)
            started = self.io.now_s()
            try:
                self.io.start(plan)
                meanwhile()
                final = self.io.wait_arrival(plan, contact=True)
            finally:
                self.motion_intervals.append((started, self.io.now_s(), label))
            record.ideal_s += plan.ideal_duration_s
            return final
        except ExecutionFailed:
            self.io.wait_rest(SETTLE_AFTER_CONTACT_S)
            return self.io.current_q()

    def _not_run(self, plan, from_xyz: np.ndarray, at_q: np.ndarray) -> bool:
        """``plan``, which goes farther than NOT_RUN_M, left the tool within NOT_RUN_M of
        ``from_xyz``, where it stood when it was sent."""
        final_q = getattr(plan, "final_q", None)
        if final_q is None:
            return False
        tool = self.io.tool_pose
        return float(np.linalg.norm(tool(final_q)[:3, 3] - from_xyz)) > NOT_RUN_M and \
            float(np.linalg.norm(tool(at_q)[:3, 3] - from_xyz)) < NOT_RUN_M

    def _ask_again_from_rest(self, plan) -> str:
        """``plan``'s request (its goal and options) asked for again from where the arm rests."""
        self.io.wait_rest(SETTLE_AFTER_CONTACT_S)
        kind, goal = plan.request
        if kind == "joint":
            return self.io.plan_joint(self.io.current_q(), goal, plan.options)
        return self.io.plan_cartesian(self.io.current_q(), goal, plan.options)

    def _execute_replanning(self, plan, replan, label: str, record: PickRecord):
        """Run ``plan`` (None: plan it now). A move the driver refused, or that did not end
        in time, is planned again from where the arm rests (``replan()`` returns the planner
        key; it sends the task's own fresh joint state as the start, so a planner busy with
        other work does not judge it stale) up to ``motion_retries`` times: near contact an
        arm can creep after a plan was made from its position, and the driver rightly refuses
        a start that far off. Returns the plan that ran."""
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
                return plan
            except ExecutionFailed:
                if attempt == self.settings.motion_retries:
                    raise
                plan = None

    def _planned_again(self, plan, replan, label: str, record: PickRecord):
        """``plan``, or where the planner refused it or did not answer it by its deadline, the
        same move asked for again from where the arm rests (``replan()`` returns the key) up
        to ``motion_retries`` times; ``TaskFailed`` after that. For the transfer and the
        return, which nothing else can stand in for. A return left unanswered ended seed
        1031's run in the 1000-pick soak at 9e4cc12 ("no return motion: waited 10.0 s (sim)
        for plan"): perception answered no look for 15 s (wall), then the planner nothing for
        40 s while the arm held a jar over the target, and both answered again after."""
        for _ in range(self.settings.motion_retries):
            if not plan.failed:
                return plan
            record.add_note(f"{label} asked for again: {plan.reason}")
            self.io.wait_rest(SETTLE_AFTER_CONTACT_S)
            plan = self._wait_plan(replan(), record, label)
        if plan.failed:
            raise TaskFailed(f"no {label} motion: {plan.reason} "
                             f"({self.settings.motion_retries + 1} times)")
        return plan

    def _back_out(self, pick, above_source, lift_options: str, pace: str,
                  record: PickRecord):
        """The lift where none straight up plans: out the way the descend came in, back along
        the cup's axis to the pick's "pre" pose and from there to above_source's pose, with
        the held body, else without it. Returns the plan and its path. A pick the planner
        reached only with the approach shortened to 30 mm (``short_approach_m``) has its wrist
        near the edge of its reach, and 80 mm straight up from there can lie beyond it: seed
        1070's cereal box in the 1000-pick soak at 90fc2bf sealed, no lift planned, and the run
        failed ("cannot lift out of the source bin")."""
        io = self.io
        path = [pick["pre"], io.tool_pose(above_source)]
        plan = None
        for options in (lift_options, f"start=planned{pace}"):
            plan = self._wait_plan(io.plan_cartesian(io.current_q(), path, options), record,
                                   "lift")
            if not plan.failed:
                record.add_note("lifted back along the descend")
                break
        return plan, path

    def _retreat(self, lift, lift_path, above_source, record: PickRecord) -> None:
        """Out of the bin without a seal, along the lift (the suction is off), and onto
        above_source, which the next descend is planned from. Like the lift, a retreat the
        driver refused, that did not end in time or that could not be planned with the held
        body is planned again from where the arm rests: a cup stopped 0.039 rad (joint 4)
        short of the contact the lift was planned from, the driver refused that start, and the
        run failed (soak, seed 1009). A retreat ends at the lift's end in the posture its
        straight line leaves the redundant arm in (or higher, a raised lift): without the move
        onto above_source, the driver refused the next descend's start (0.010-0.185 rad, 25
        times in the 1000-pick soak at cd34cfe)."""
        retreated = self._execute_replanning(lift, lambda: self.io.plan_cartesian(
            self.io.current_q(), lift_path, "start=planned"), "retreat", record)
        self._onto(above_source, retreated, "start=planned", "retreat", record)

    def _onto(self, named_q, ran, options: str, label: str, record: PickRecord) -> None:
        """After ``ran``, a straight tool line to the pose of the named configuration
        ``named_q``: where the redundant arm ended it in another posture (a lift or raise
        planned again, from where the cup stopped short or, without the held body, from where
        the arm rested), a small joint move onto ``named_q``,
        which the next motion was planned from. Without it the driver refused that motion's
        start (CI, planner_node-1: 0.079 rad off on joint 3) and the run failed."""
        final_q = getattr(ran, "final_q", None)
        if final_q is None or float(np.max(np.abs(np.asarray(final_q) - named_q))) <= \
                POSTURE_RAD:
            return
        self._execute_replanning(None, lambda: self.io.plan_joint(
            self.io.current_q(), named_q, options), label, record)

    def _sense(self, not_before_s: float, bin_name: str = "source"):
        return self.io.request_detection(not_before_s, bin_name)

    def _wait_detection(self, key, record: PickRecord | None):
        started = self.io.now_s()
        detection = self.io.wait_detection(key, self.settings.detect_timeout_s)
        ended = self.io.now_s()
        self.sensing_intervals.append((detection.requested_s, detection.answered_s or ended))
        self.detections.append((detection.requested_s, detection.image_stamp_s,
                                detection.result, detection.answered_s or None,
                                detection.frame_wait_ms, detection.queue_ms,
                                detection.latency_ms))
        self._record_wait(record, "sensing", started)
        return detection

    # --- the program -------------------------------------------------------------------------
    def run(self) -> str:
        io, settings = self.io, self.settings
        named = io.wait_ready()
        above_source = named["above_source"]
        start_s = self.start_s = io.now_s()
        first = PickRecord(0, started_s=start_s)
        self._enter(Phase.STARTING, first)
        detection_key = self._begin(above_source, first)
        self._carried_waits = first.waits
        empty_in_a_row = errors_in_a_row = unpickable_in_a_row = 0
        attempts_by_object = AttemptCounts()
        index = 0
        planned_descend = None  # a PlannedPick, planned ahead in async
        approach_from = ""  # the target slot a planned approach starts at (then not a key)
        # A detection to choose from again: no descend could be planned to its best pick and
        # the arm has not moved since, so what it saw still holds.
        still_valid = None
        while True:
            if io.now_s() - start_s > settings.time_limit_s:
                self.stop_reason = f"scene time limit {settings.time_limit_s:.0f} s"
                break
            index += 1
            record = PickRecord(index, started_s=io.now_s())
            # The waits of the start, or of a look that gave no pick, are this pick's
            # (counted as idle once the arm has moved).
            record.waits.extend(self._carried_waits)
            self._carried_waits = []
            self.picks.append(record)
            self._enter(Phase.SENSE, record)
            if planned_descend is None:
                if still_valid is not None:
                    detection, still_valid = still_valid, None
                else:
                    detection = self._wait_detection(detection_key, record)
                self._ask_first_target_look()  # the source's look is in: now the target's
                if detection.result == "empty":
                    empty_in_a_row += 1
                    if empty_in_a_row >= settings.empty_detections_to_stop:
                        self._drop_record()
                        self.stop_reason = "source bin empty"
                        break
                    detection_key = self._sense(io.now_s())
                    self._drop_record()
                    index -= 1
                    continue
                if detection.result == "error":  # a bad frame: look again, a few times
                    errors_in_a_row += 1
                    if errors_in_a_row > settings.max_detection_errors:
                        raise TaskFailed(f"perception failed {errors_in_a_row} times in a row: "
                                         f"{detection.reason}")
                    detection_key = self._sense(io.now_s())
                    self._drop_record()
                    index -= 1
                    continue
                empty_in_a_row = errors_in_a_row = 0
                choice = self._choose(detection, attempts_by_object)
                if choice is None:
                    self._drop_record()
                    unpickable_in_a_row += 1
                    if unpickable_in_a_row < settings.unpickable_detections_to_stop:
                        detection_key = self._sense(io.now_s())  # another frame, another fit
                        index -= 1
                        continue
                    # Move the clutter, then look again.
                    if len(self.stir_records) < settings.max_stirs:
                        swept = self._stir(detection, above_source, index)
                        if swept is not None:  # what failed along the push lies elsewhere now
                            attempts_by_object.clear_near(*swept, STIR_MOVES_WITHIN_M)
                        unpickable_in_a_row = 0
                        detection_key = self._sense(io.now_s())
                        continue
                    self.stop_reason = (
                        f"nothing pickable left: {detection.reason or detection.result} "
                        f"(not picked: {detection.rejected or 'none'}; "
                        f"left out by the task: {'; '.join(self.left_out_last_look) or 'none'}; "
                        f"{len(self.stir_records)} stirs)")
                    break
                unpickable_in_a_row = 0
                pick, seen = choice
                self._enter(Phase.PLAN_DESCEND, record)
                descend_key = self._request_descend(above_source, pick)
            else:
                descend_key, pick, seen, detection, _ = planned_descend
                planned_descend = None
                self._enter(Phase.PLAN_DESCEND, record)
            record.object_name = seen.name if seen else "unknown"
            # A key, or the plan itself: an approach from over the target slot, taken only
            # once it was planned (the arm stands there, not over the source bin)
            if isinstance(descend_key, str):
                descend = self._wait_plan(descend_key, record, "descend")
                record.descend_from = "above_source"
            else:
                descend, record.descend_from = descend_key, approach_from
            if descend.failed:
                descend, pick = self._descend_again(descend, pick, above_source, record,
                                                    seen, detection)
            if descend.failed:
                record.result = "plan_failed"
                record.note = f"descend: {descend.reason}"
                self.failed_attempts += 1
                self._close(record)
                if UNREACHABLE in descend.reason:
                    # No straight approach from above the bin, every retry tried: asking
                    # again after another look gives the same answer until the pile changes
                    # (a stir clears the count). The next pick of the same look, at once.
                    attempts_by_object.add(pick["seen"], _name(record),
                                           settings.max_attempts_per_object)
                    still_valid = detection
                    continue
                attempts_by_object.add(pick["seen"], _name(record))
                detection_key = self._sense(io.now_s())
                continue
            box = held_box_in_tool(seen, pick["contact"]) if seen else (
                settings.largest_extent_m, settings.largest_extent_m, settings.largest_extent_m)
            # Its outline about the cup's axis: (length, width, yaw from the tool's x). The
            # planner checks that box, turned by the yaw (smaller than its box in tool axes,
            # which for a box held askew hit the walls where the outline fits).
            footprint = footprint_in_tool(seen, pick["contact"]) if seen else (
                box[0], box[1], 0.0)
            length, width, yaw_rad = footprint
            held = (f"box:{length:.3f},{width:.3f},{box[2]:.3f},{math.degrees(yaw_rad):.1f}"
                    if seen else "envelope")
            speed = self._carry_speed(seen, pick["contact"]) if seen is not None else 1.0
            pace = f";speed={speed:.2f}" if speed < 1.0 else ""
            record.carry_speed = speed
            # Ahead of time in both modes: these do not depend on what the cameras see. A held
            # object that would hang into another one's top over the source bin (a shoe box
            # on its end, with a cereal box standing beside it: the transfer swept the cereal
            # box out over the wall) is lifted higher, and its transfer planned from there.
            lift_end = io.tool_pose(above_source)
            raise_m = self._lift_raise_m(seen, detection, lift_end[2, 3] - box[2])
            lift_end[2, 3] += raise_m
            lift_path = [pick["up"], lift_end]
            record.lift_raise_m = raise_m
            # Async: planned ahead from where the descend ends and from LIFT_ALSO_FROM_M
            # before that: the cup stops where the object stops it, and a lift more than 0.008
            # rad (about 4 mm there) from where it stopped is planned again at contact, while
            # the arm waits. Sequential: planned once, from where the cup stopped, after the
            # grasp.
            lift_options = f"held={held};start=planned{pace}{self._blend()}"
            lifts = []
            if settings.mode == "async":
                lift_starts = [descend.final_q]
                short_q = self._configuration_at(
                    descend, along_tool_z(pick["contact"], -LIFT_ALSO_FROM_M))
                if short_q is not None and \
                        float(np.max(np.abs(short_q - descend.final_q))) > CONTACT_REPLAN_RAD:
                    lift_starts.append(short_q)
                lifts = [(q, io.plan_cartesian(q, lift_path, lift_options), True)
                         for q in lift_starts]
            place_radius_m = 0.5 * float(np.hypot(footprint[0], footprint[1]))
            chosen: list[PlaceChoice] = []
            transfer_key = None  # a raised lift's transfer starts where that lift ends
            self._enter(Phase.DESCEND, record)
            suction_after_s = self._suction_on_after_s(descend, above_source)
            if not suction_after_s:
                io.set_suction(True)
            # Room kept on the target's floor for the largest object still in the source bin,
            # as this pick's look saw it (the held object left out).
            keep_free_m = largest_footprint_m(
                [other for other in detection.objects if other is not seen])
            # Where it goes: async, chosen while the arm descends (before it, the choice kept
            # the arm waiting up to 0.2 s), from the target's latest look if it is in by then;
            # sequential, before the descend, as all its planning is.
            choose = functools.partial(self._choose_spot, record, named, box, footprint, seen,
                                       chosen, keep_free_m)
            if settings.mode != "async":
                started = io.now_s()
                choose()
                self._record_wait(record, "planning placement", started)
            if settings.mode == "async":
                meanwhile = functools.partial(
                    self._while_descending, choose, lifts, lift_path, pace,
                    io.now_s() + LIFT_VERDICT_SHARE * descend.duration_s, suction_after_s)
            else:
                meanwhile = functools.partial(self._suction_on_into, suction_after_s) \
                    if suction_after_s else None
            try:
                at_contact = self._execute_into_contact(descend, "descend", record,
                                                        meanwhile=meanwhile)
            except MoveNotRun as error:  # the arm stands where it stood: nothing to grasp
                io.set_suction(False)
                record.result = "not_run"
                record.note = f"descend: {error}"
                self.failed_attempts += 1
                attempts_by_object.add(pick["seen"], _name(record))
                self._close(record)
                detection_key = self._sense(io.now_s())
                continue
            if not chosen:  # the move failed before it was under way
                choose()
            spot = chosen[0]
            slot = spot.slot
            off_rad = [float(np.max(np.abs(at_contact - q))) for q, _, _ in lifts]
            near = [lifts[i] for i in sorted(  # with the held body first, then the nearest
                (i for i, off in enumerate(off_rad) if off <= CONTACT_REPLAN_RAD),
                key=lambda i: (not lifts[i][2], off_rad[i]))]
            if not near and settings.mode == "async":
                # The cup stopped elsewhere: lift from there, planned while the seal forms.
                near = [(at_contact, io.plan_cartesian(at_contact, lift_path, lift_options),
                         True)]
                off_m = float(np.linalg.norm(io.tool_pose(at_contact)[:3, 3]
                                             - io.tool_pose(descend.final_q)[:3, 3]))
                record.note = f"lift planned at contact: the cup stopped {1000 * off_m:.1f} mm " \
                    "off the descend's end"
            if settings.mode == "async" and not raise_m:
                # Asked for after that lift, not during the descend: the planner answers in
                # order, and a lift queued behind the lowerings kept the arm waiting after the
                # seal (0.19 s a pick); lift and transfer leave them 2 s.
                transfer_key, place_keys, return_key = self._request_place(
                    above_source, spot, named, held, box[2], pace, footprint_m=footprint)
            self._enter(Phase.GRASP, record)
            sealed = io.wait_vacuum(True, settings.grasp_wait_s)
            if not sealed:
                sought_q = self._seek(pick, at_contact, record)
                if sought_q is not None:  # the lifts planned from the descend's end are off
                    at_contact, near = sought_q, []
                    sealed = io.vacuum()
            if not near:  # sequential, or sought on: from where the cup stopped, now
                near = [(at_contact, io.plan_cartesian(at_contact, lift_path, lift_options),
                         True)]
            for _, key, _ in near:  # with the held body first, then without it
                lift = self._wait_plan(key, record, "lift")
                if not lift.failed:
                    break
            if lift.failed:  # lift without the held body: the check is then the arm's only
                lift = self._wait_plan(io.plan_cartesian(
                    io.current_q(), lift_path, f"start=planned{pace}"), record, "lift")
            if lift.failed and raise_m:  # no higher: to above the source bin, as before
                raise_m = record.lift_raise_m = 0.0
                lift_path = [pick["up"], io.tool_pose(above_source)]
                lift = self._wait_plan(io.plan_cartesian(
                    io.current_q(), lift_path, f"start=planned{pace}"), record, "lift")
            if lift.failed:  # none straight up: back out the way the descend came in
                raise_m = record.lift_raise_m = 0.0
                lift, lift_path = self._back_out(pick, above_source, lift_options, pace, record)
            if not sealed:
                self._enter(Phase.RETREAT, record)
                io.set_suction(False)
                self._retreat(lift, lift_path, above_source, record)
                record.result = "no_seal"
                record.add_note(self._unsealed(pick, at_contact, detection))
                self.failed_attempts += 1
                attempts_by_object.add(pick["seen"], _name(record), unsealed=True)
                self._close(record)
                detection_key = self._sense(io.now_s())
                continue
            self._enter(Phase.LIFT, record)
            if lift.failed:
                raise TaskFailed(f"cannot lift out of the source bin: {lift.reason}")
            if transfer_key is None and settings.mode == "async":  # planned while it lifts
                transfer_key, place_keys, return_key = self._request_place(
                    above_source, spot, named, held, box[2], pace,
                    transfer_from=lift.final_q if raise_m else None, footprint_m=footprint)
            lifted = self._execute_replanning(
                lift, lambda path=lift_path, pace=pace: io.plan_cartesian(
                    io.current_q(), path, f"start=planned{pace}"), "lift", record)
            if not self._held_after_lift(record, pick, attempts_by_object, lifted,
                                         above_source):
                detection_key = self._sense(io.now_s())
                continue
            attempts_by_object.pile_changed()  # out of the bin: what was put off is tried
            if not raise_m:
                self._onto(above_source, lifted, f"held={held};start=planned{pace}", "lift",
                           record)
            elif settings.mode == "async" and lifted is not lift:  # it ended elsewhere
                transfer_key = self._request_transfer(lifted.final_q, spot, named, pace)
            if settings.mode != "async":  # the transfer and the first lowering, no more
                transfer_key, place_keys, return_key = self._request_place(
                    above_source, spot, named, held, box[2], pace,
                    transfer_from=lifted.final_q if raise_m else None,
                    footprint_m=footprint, when_needed=True)
                place_keys[0] = place_keys[0]()
                self._wait_answered([transfer_key, place_keys[0]], record, "transfer")
            transfer = self._wait_plan(transfer_key, record, "transfer")
            if transfer.failed and raise_m:  # down onto above the source bin, and from there
                self._onto(above_source, lifted, f"held={held};start=planned{pace}", "lift",
                           record)
                transfer = self._wait_plan(self._request_transfer(above_source, spot, named,
                                                                  pace), record, "transfer")
            transfer = self._planned_again(
                transfer, lambda spot=spot, pace=pace: self._request_transfer(
                    io.current_q(), spot, named, pace), "transfer", record)
            self._enter(Phase.TRANSFER, record)
            # Once the arm and what it holds are out of the source camera's view of the bin
            # (a held object still over it was seen as one more object there, and picked)
            if settings.mode == "async":
                self._execute_and_sense(transfer, "transfer", record,
                                        self._source_clear_after_s(transfer, box))
                detection_key = self._pending_detection
            else:
                self._execute(transfer, "transfer", record)
            # The next pick's approach from over this slot: async, asked for as soon as the
            # look is in (checked at each step from here on, without waiting)
            ahead = None
            look = (named[slot], detection_key, attempts_by_object, record)
            # Lost on the way (the vacuum says so at the end of the transfer): nothing is
            # lowered, and the arm goes on to the next pick from over the slot.
            carried = io.vacuum()
            if not carried:
                record.add_note("vacuum lost during the transfer: fell between the bins or "
                                "into one (the next looks say where)")
            place = NOTHING_TO_LOWER
            for place_key in place_keys if carried else ():  # above the pile, else the rim
                place = self._wait_plan(_asked(place_key), record, "place")
                if not place.failed:
                    break
            # async: the raise planned while the object is lowered (sequential: once let go),
            # asked for before the next approach: the planner answers in order, and the raise,
            # queued behind an approach, kept the arm waiting over the slot (0.27 s a pick)
            raise_key = io.plan_cartesian(
                place.final_q, [io.tool_pose(named[slot])], "start=planned") \
                if settings.mode == "async" and not place.failed else None
            ahead = self._look_ahead_async(ahead, *look)
            lowered = not place.failed
            if lowered:  # lowered: a short drop stays in the bin
                self._enter(Phase.PLACE, record)
                # Into contact: the pile in the target bin may stand higher than the rim (the
                # planner does not know it); where it stops the object, the object is placed,
                # and the rise is planned from where the arm rests once it has let go.
                try:
                    at_place = self._execute_into_contact(place, "place", record)
                    if float(np.max(np.abs(at_place - place.final_q))) > CONTACT_REPLAN_RAD:
                        raise_key = None
                except MoveNotRun as error:  # let go over the slot, where the arm stands
                    record.add_note(f"{error}: let go over the slot")
                    lowered = False
            ahead = self._look_ahead_async(ahead, *look)
            self._enter(Phase.RELEASE, record)
            still_held = io.vacuum()
            io.set_suction(False)
            io.wait_vacuum(False, settings.release_wait_s)
            if still_held:
                record.result = "transferred"
                self.transferred += 1
                self._placed_area[slot] = self._placed_area.get(slot, 0.0) + (
                    float(np.prod(seen.size_m[:2])) if seen else 0.01)
                support_z_m = settings.target_rim_z_m if spot.support_z_m is None else \
                    spot.support_z_m
                axis = footprint_axis_world(io.tool_pose(named[slot]), footprint[2]) \
                    if spot.x_axis_world is None else spot.x_axis_world
                self._unseen_placements.append(LetGo(
                    record.index, spot.xy_world, axis, footprint[:2],
                    support_z_m + float(box[2])))
            else:
                record.result = "dropped"
                if carried:  # (lost in the transfer: said so above)
                    record.add_note("vacuum lost while lowered into the target bin: fell "
                                    "into it or over its wall (the target's next look says)")
                self.failed_attempts += 1
            ahead = self._look_ahead_async(ahead, *look)
            if lowered:  # (not lowered, the arm stands over the slot already)
                self._enter(Phase.RAISE, record)
                over_slot = io.tool_pose(named[slot])
                raised = self._execute_replanning(
                    None if raise_key is None else self._wait_plan(raise_key, record, "raise"),
                    lambda over=over_slot: io.plan_cartesian(
                        io.current_q(), [over], "start=planned"), "raise", record)
                self._onto(named[slot], raised, "start=planned", "raise", record)
            if settings.approach_from_target and ahead is None:
                # async: the look may have come in during the raise; sequential: look now,
                # the arm out of the source camera's view, and wait for it
                key = detection_key if settings.mode == "async" else self._sense(io.now_s())
                ahead = self._look_ahead(named[slot], key, attempts_by_object, record,
                                         wait=settings.mode != "async")
            if isinstance(ahead, PlannedPick):
                approach = self._wait_plan(ahead.plan, record, "approach")
                if not approach.failed and self._moved_since_seen(ahead, record):
                    ahead = "moved"  # the usual way: back over the source bin, look again
                elif not approach.failed:  # straight to the next pick: no return
                    if record.result == "transferred":
                        # Looked at once the arm is busy in the source bin (at the next lift or
                        # retreat): asked for during the approach, the look was processed while
                        # the lift was planned at contact, on the same two cores, and the arm
                        # waited for the lift; the next placement is chosen before either look
                        # is in, so it learns nothing later.
                        self._target_look_due = (record, spot, place_radius_m)
                    planned_descend = ahead._replace(plan=approach, check_key=None)
                    approach_from = slot
                    self._close(record)
                    continue
            back = self._planned_again(
                self._wait_plan(_asked(return_key), record, "return"),
                lambda: io.plan_joint(io.current_q(), above_source, "start=planned"),
                "return", record)
            self._enter(Phase.RETURN, record)
            # The target camera looks once the arm is away: async, during the return;
            # sequential, after it, and the arm waits for the look.
            if record.result == "transferred" and settings.mode == "async":
                self._look_at_target(record, spot, place_radius_m, back.duration_s)
            if isinstance(ahead, PlannedPick):  # its approach could not be planned: the usual way
                if settings.mode == "async":  # its descend planned while the arm returns
                    planned_descend = ahead._replace(
                        plan=self._request_descend(above_source, ahead.pick), check_key=None)
                else:  # sense, plan, move: planned once there, from the same look
                    still_valid = ahead.detection
                self._execute(back, "return", record)
            elif ahead is not None:  # nothing to pick, or it moved: look again, from there
                self._execute(back, "return", record)
                detection_key = self._sense(io.now_s())
            elif settings.mode == "async":
                planned_descend = self._return_and_plan_next(back, record, detection_key,
                                                             attempts_by_object, above_source)
                if planned_descend == "empty" or planned_descend == "nothing":
                    detection_key = self._sense(io.now_s())
                    planned_descend = None
            else:
                self._execute(back, "return", record)
                detection_key = self._sense(io.now_s())
            if settings.mode != "async":
                if record.result == "transferred":
                    self._look_at_target(record, spot, place_radius_m, leave_s=0.0)
                self._wait_target_look(record)
            self._close(record)
        if self._target_look_due is not None:  # the last placement, not looked at yet
            due, self._target_look_due = self._target_look_due, None
            self._look_at_target(*due, leave_s=0.0)
        self._check_placement()
        self._enter(Phase.DONE)
        return self.stop_reason

    def _inside_source(self, lines: list) -> list:
        """The stir's pushes (direction, through, (back, ahead)), each cut to keep the tool
        (its widest radius, ``tool_radius_m``), the planner's padding and STIR_WALL_MARGIN_M
        from the source bin's walls (push_inside); those left without a push dropped, the same
        push once."""
        clear_m = self.settings.tool_radius_m + self.settings.wall_padding_m + \
            STIR_WALL_MARGIN_M
        bin_pose = self.io.bin_pose("source")
        inside = {}  # by the push's numbers to the micrometre: the same push once
        for direction, through_xy, lengths in lines:
            cut = push_inside(through_xy, direction, *lengths, bin_pose, clear_m)
            if cut is not None:
                key = tuple(np.round(np.concatenate([direction, through_xy, cut]), 6))
                inside.setdefault(key, (direction, through_xy, cut))
        return list(inside.values())

    def _stir(self, detection, above_source, index: int):
        """Recovery when objects are seen but none can be picked (a box leaning on a wall past
        the seal's tilt, picks out of reach): a slow straight push through a seen object (of
        those the last look left out, over their attempt limit or out of the arm's reach, where
        it left any out, else of all: the highest first, the next highest at the next stir,
        ``stir_target``) toward the bin's
        centre (or away from it, where the wall leaves no room to start),
        as the puzzle system mixes its pieces, and back over the bin. Recorded in the report's
        ``stirs``, not as a pick attempt. Returns the (start, end) xy [m, world] the push swept
        at the pushing height, or None where no push ran (nothing moved)."""
        io, settings = self.io, self.settings
        record = PickRecord(index, started_s=io.now_s(), result="stir")
        self.stir_records.append(record)  # not a pick attempt
        self._enter(Phase.STIR, record)
        over = io.tool_pose(above_source)
        centre_xy = over[:2, 3]
        if detection.objects:
            # The objects the last look left out are the ones to move, each stir the next of
            # them: those over their attempt limit, and those put off as out of the arm's reach
            # (toward the bin's centre: away from the base where one lay too near it, toward it
            # on the far side). Pushing only those put off, at d5661b1, left a soap bar that
            # failed to seal where it lay to be tried again after each stir, 12 times (seed
            # 1036 of its soak).
            target = stir_target(self.stuck_last_look or detection.objects,
                                 len(self.stir_records) - 1)
            record.object_name = target.name
            target_xy, push_z = target.pose_world[:2, 3], target.pose_world[2, 3]
        else:  # seen occupied, nothing fitted: through the middle, low
            target_xy, push_z = centre_xy, settings.target_rim_z_m - 0.08
        push_z = max(push_z - settings.stir_depth_m, 0.03)
        toward = centre_xy - target_xy
        toward = toward / np.linalg.norm(toward) if np.linalg.norm(toward) > 0.03 else \
            np.array([1.0, 0.0])
        long, short = settings.stir_half_length_m, 0.4 * settings.stir_half_length_m
        # Against a wall there is no room to start behind the object, or to end past it:
        # each way, the long push, then ones cut short at the start or the end; then along
        # the wall either way, on a line STIR_SIDE_INWARD_M nearer the centre (a soap bar by
        # the far wall, on a can, had no push toward the centre or away that planned: seed
        # 1063). Each from just above the pile where that plans, else from the height of
        # above_source: from there the arm could not reach down over the far side of the bin
        # (seed 1067: the three pushes at a can by the far wall refused, out of reach, so it
        # was left in the bin; from 0.15 m above the push, the first ran and the can came out).
        # Each cut to the bin's inside first (_inside_source).
        side = np.array([-toward[1], toward[0]])
        lines = [(direction, target_xy, lengths) for direction in (toward, -toward)
                 for lengths in ((long, long), (short, long), (long, short), (short, short))]
        lines += [(direction, target_xy + STIR_SIDE_INWARD_M * toward, (short, long))
                  for direction in (side, -side)]
        lines = self._inside_source(lines)
        entries_z = (min(over[2, 3], push_z + STIR_ENTRY_ABOVE_M), over[2, 3])
        plan = FailedPush("every push would meet a wall of the source bin")
        for (direction, through_xy, (back, ahead)), entry_z in itertools.product(
                lines, entries_z):
            points = []
            for xy, z in ((through_xy - back * direction, entry_z),
                          (through_xy - back * direction, push_z),
                          (through_xy + ahead * direction, push_z),
                          (through_xy + ahead * direction, entry_z)):
                pose = over.copy()
                pose[:2, 3], pose[2, 3] = xy, z
                points.append(pose)
            plan = self._wait_plan(io.plan_cartesian(
                above_source, points, f"start=planned;speed={settings.stir_speed}"), record,
                "stir")
            if not plan.failed:
                break
        swept = None
        if plan.failed:
            record.result = "stir_failed"
            record.note = f"no push could be planned: {plan.reason}"
        else:
            try:
                self._execute_into_contact(plan, "stir", record)
            except MoveNotRun as error:  # the arm stands over the source bin still
                record.result = "stir_failed"
                record.note = str(error)
            else:
                swept = (points[1][:2, 3], points[2][:2, 3])
                self._execute_replanning(None, lambda: io.plan_joint(
                    io.current_q(), above_source, "start=planned"), "to source", record)
        self._close(record)
        return swept

    def _held_after_lift(self, record: PickRecord, pick, attempts_by_object: dict, lifted,
                         above_source) -> bool:
        """False when the vacuum was lost during the lift: the object came off the cup over
        the source bin and fell back into it. Then nothing is carried to the target and back
        (5 s a time, four times in a row for a shoe box at seed 0): the suction goes off, the
        arm goes onto above_source where the lift ended off it (raised, or in another
        posture), the attempt counts against the object, and the caller looks again."""
        if self.io.vacuum():
            return True
        record.result = "dropped"
        record.add_note("vacuum lost during the lift: fell back into the source bin")
        self.failed_attempts += 1
        attempts_by_object.add(pick["seen"], _name(record))
        self.io.set_suction(False)
        self._onto(above_source, lifted, "start=planned", "lift", record)
        self._close(record)
        return False

    def _already_at(self, q: np.ndarray) -> bool:
        """The arm stands within ALREADY_THERE_RAD of ``q``: a move there would have no length,
        and toppra has no timing for one."""
        return float(np.max(np.abs(self.io.current_q() - q))) <= ALREADY_THERE_RAD

    def _put_back_held(self, above_source, record: PickRecord) -> None:
        """The arm holds an object nobody here picked (the task node that did was restarted):
        carry it over the source bin, lower it until it rests on the pile there, let go, and
        pick it again like any other. The report says so."""
        io, settings = self.io, self.settings
        tool_now, over = io.tool_pose(io.current_q()), io.tool_pose(above_source)
        inside = self._bin_around(tool_now[:3, 3])
        if inside is not None:
            # Killed mid-pick or mid-place, the cup is down in a bin: what it holds, hanging
            # below the cup, lies between the walls, where it was or just above where it was to
            # go. Let go right there: carried out and lowered again into a pile it cannot see, a
            # cereal box met the pile, the seal overloaded, and the cup, still lowering, pressed
            # into the freed box and flung it out of the bin (CI, task_node-0).
            io.set_suction(False)
            io.wait_vacuum(False, settings.release_wait_s)
            self.put_back_at_start = f"let go where it was, the cup down in the {inside} bin"
            self._rise_out(above_source, over, record, "rise")
            self._execute_replanning(None, lambda: io.plan_joint(
                io.current_q(), above_source, "start=planned"), "to source", record)
            return
        if tool_now[2, 3] < over[2, 3] - RISE_FIRST_BELOW_M:
            # Killed mid-pick or mid-place, the cup is down in a bin: the largest catalogued
            # object hung under it would reach through the floor, so no plan can start with
            # that envelope. Out the way it came in: back along the cup's axis, then straight
            # up to the height above the bins (turning the cup to its attitude there), checked
            # for the arm alone; across to above the source bin only then, with the envelope.
            # Where the wrist cannot rise straight, on the diagonal to above the source bin, as
            # a pick's lift goes.
            self._rise_out(above_source, over, record, "rise, holding")
        if not self._already_at(above_source):
            # Killed between the lift and the transfer, the arm may be there already (a run
            # in a suite failed asking for that move).
            self._execute_replanning(
                None, lambda: io.plan_joint(io.current_q(), above_source,
                                            "held=envelope;start=planned"),
                "to source, holding", record)
        # Down into the bin until what it holds rests on the pile (a move into contact, slow:
        # nobody knows how far it hangs), checked for the arm alone. Released where the
        # largest catalogued object would clear the rim (as before), a cereal box fell 25 cm
        # and lay tilted past the seal's reach.
        low = io.tool_pose(above_source)
        low[2, 3] = settings.target_rim_z_m + settings.place_clearance_m
        lower = self._wait_plan(io.plan_cartesian(
            above_source, [low], f"start=planned;speed={PUT_BACK_SPEED}"), record, "put back")
        lowered = not lower.failed
        if lowered:
            try:
                self._execute_into_contact(lower, "put back", record)
            except MoveNotRun as error:  # let go over the source bin, where the arm stands
                record.add_note(f"{error}: let go over the source bin")
                lowered = False
        io.set_suction(False)
        io.wait_vacuum(False, settings.release_wait_s)
        self.put_back_at_start = "carried over the source bin and " + (
            "lowered onto the pile there" if lowered else "let go from there")
        if lowered:
            self._execute_replanning(None, lambda: io.plan_joint(
                io.current_q(), above_source, "start=planned"), "rise", record)

    def _rise_out(self, above_source, over, record: PickRecord, label: str) -> None:
        """From the cup down in a bin: back along the cup's axis, then straight up to the
        height above the bins (turning the cup to its attitude there), checked for the arm
        alone; where the wrist cannot rise straight, on the diagonal to above the source bin,
        as a pick's lift goes."""
        io = self.io

        def out(then):
            now = io.tool_pose(io.current_q())
            return io.plan_cartesian(io.current_q(), [
                along_tool_z(now, -self.settings.approach_m), then(now)], "start=planned")

        def straight_up(now):
            up = over.copy()
            up[:2, 3] = now[:2, 3]
            return up
        rise = self._wait_plan(out(straight_up), record, label)
        self._execute_replanning(None if rise.failed else rise,
                                 lambda: out(lambda now: over), label, record)

    def _carry_speed(self, seen, contact_world: np.ndarray) -> float:
        """The share of the joint limits the object ``seen``, sealed at ``contact_world``, is
        carried at (grasp.carry_speed; an uncatalogued one at full speed)."""
        settings = self.settings
        mass_kg = dict(settings.object_masses_kg).get(seen.name)
        if mass_kg is None:
            return 1.0
        # At the cup's attitude at the seal, the most tilted of the carry (the lift turns it
        # upright on its way to above the source bin): its static load is the largest there.
        return carry_speed(mass_kg, centre_in_tool(seen, contact_world),
                           settings.cup_holding_force_n, settings.cup_radius_m,
                           settings.cup_shear_friction, settings.full_speed_acceleration_m_s2,
                           settings.slowest_carry_speed, world_up_in_tool(contact_world))

    def _bin_around(self, tool_xyz_world) -> str | None:
        """The bin the cup is down in: ``tool_xyz_world`` over its sure inside and no higher
        than place_clearance_m above its rim; or None."""
        x, y, z = (float(v) for v in tool_xyz_world)
        for name, cx, cy, yaw, half_x, half_y, rim_z in self.settings.bin_insides:
            along = (x - cx) * math.cos(yaw) + (y - cy) * math.sin(yaw)
            across = -(x - cx) * math.sin(yaw) + (y - cy) * math.cos(yaw)
            if abs(along) <= half_x and abs(across) <= half_y and \
                    z <= rim_z + self.settings.place_clearance_m:
                return name
        return None

    def _begin(self, above_source, first: PickRecord) -> str:
        """Onto above_source from wherever the arm stands, and the first looks: the source
        bin's key is returned (its answer is read in the first pick)."""
        io, settings = self.io, self.settings
        detection_key = None
        self._first_target_look = first
        if io.vacuum():  # started again while the arm holds an object (a task node crash)
            self._put_back_held(above_source, first)
        elif not self._already_at(above_source):
            q = io.current_q()
            if settings.mode == "async" and not io.in_view(q, "source"):
                # The source camera looks before the arm sets off, where it stands out of its
                # view (the cell's home is between the bins): the look is in about when the arm
                # is over the source bin. The target's first look is asked for once it is in
                # (in the first pick): asked together, the two queued at perception, and the
                # target's, served first, held up the first descend (by 0.3 s in a check).
                detection_key = self._sense(io.now_s())
                # The arm moves into the source camera's view: only once its frame is taken.
                started = io.now_s()
                if not io.wait_frame("source", float(detection_key), FRAME_WAIT_S):
                    first.add_note(f"no source frame within {FRAME_WAIT_S} s of the first look; "
                                   "the arm set off regardless")
                self._record_wait(first, "camera frame", started)
            # From where the arm stands (the driver checks it is still there when it runs).
            self._execute_replanning(
                None, lambda: io.plan_joint(io.current_q(), above_source, "start=planned"),
                "to source", first)
        # The target bin as it is before the first placement: a bin that is not empty, or one
        # the first object is put into the middle of, is full early.
        if detection_key is None:  # the target's look first, read before the source is asked
            self._ask_first_target_look()
            started = io.now_s()
            self._check_placement()
            self._record_wait(first, "sensing target", started)
            detection_key = self._sense(io.now_s())
        return detection_key

    def _drop_record(self) -> None:
        """The pick just begun is not one (the look found nothing to pick): its waits go on to
        the next."""
        self._carried_waits = self.picks.pop().waits

    def _source_clear_after_s(self, plan, held_box_m) -> float:
        """How long into ``plan`` the arm and the box it holds leave the source camera's view
        of the bin for the rest of it (its end, where they never do)."""
        points = plan.msg.points if getattr(plan, "msg", None) is not None else []
        step = max(1, len(points) // VIEW_SAMPLES)
        samples = list(points[::step]) + ([points[-1]] if points else [])
        times = [time_to_seconds(p.time_from_start) for p in samples]
        seen = [self.io.in_view(np.array(p.positions, dtype=float), "source", held_box_m)
                for p in samples]
        clear_s = clear_from_s(times, seen)
        return plan.duration_s if clear_s is None else min(plan.duration_s,
                                                           clear_s + VIEW_MARGIN_S)

    def _ask_first_target_look(self) -> None:
        """The target camera's first look, once: at the start, or once the source's early
        look is in."""
        if self._first_target_look is not None:
            first, self._first_target_look = self._first_target_look, None
            self._placement_pending = (first, self._sense(self.io.now_s(), "target"))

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
        self.sensing_intervals.append((seen.requested_s, seen.answered_s or self.io.now_s()))
        if seen.result == "error":
            record.placement = f"not checked: {seen.reason}"
            return
        before_px, before_heights = self._target_occupied_px, self._target_heights
        self._target_occupied_px = seen.occupied_px
        if seen.heights is not None:
            self._target_heights = seen.heights
            record.target_heights = seen.heights.encode()
            # This look came after that placement and every one before it: they are in it.
            self._unseen_placements = [u for u in self._unseen_placements
                                       if u.index > record.index]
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
    def _execute_and_sense(self, plan, label, record, sense_after_s: float) -> None:
        """Run ``plan``; ``sense_after_s`` into it, ask the source camera for a look."""
        started = self.io.now_s()
        self.io.start(plan)
        # Timed from where the joint states show the driver began it, not from the call:
        # the driver starts a plan on receipt, and the transport's delay is more sim time the
        # faster the simulator runs. Timed from the call, at the top real-time factor looks
        # saw the held object still over the bin, and the next pick was made on it.
        began_s = self.io.wait_started(plan)
        self.start_lags_s.append(began_s - started)
        self.io.wait_until(began_s + sense_after_s)
        self._pending_detection = self._sense(self.io.now_s())
        self.io.wait_arrival(plan)
        self.motion_intervals.append((started, self.io.now_s(), label))
        record.ideal_s += plan.ideal_duration_s

    def _look_at_target(self, record, spot, place_radius_m: float, leave_s: float) -> None:
        """The target camera checks the placement once the arm, on a move of ``leave_s``, is
        out of its view."""
        io = self.io
        self._check_placement()
        self._placement_pending = (record, self._sense(
            io.now_s() + self.settings.target_view_clear_fraction * leave_s, "target"))
        self._placed_at = (spot.xy_world, place_radius_m)

    def _look_ahead_async(self, ahead, *look):
        """``ahead`` once there is one; else, in async mode with approaches from the target,
        ``_look_ahead(*look)`` without waiting."""
        if ahead is not None or not self.settings.approach_from_target or \
                self.settings.mode != "async":
            return ahead
        return self._look_ahead(*look)

    def _look_ahead(self, slot_q, detection_key, attempts_by_object, record, wait=False):
        """The next pick's approach from over the target slot ``slot_q``, asked of the planner
        once the source camera's look ``detection_key`` is in (without ``wait``: None while it
        is not). Returns a ``PlannedPick`` (the approach's key, with the later look's key or
        None), or "nothing" when the look gives no pick (empty, an error, or nothing pickable: the
        usual way then looks again from over the source bin, where its stop and stir rules
        apply). The later look (async, with approach_moved_m) is asked for at once: the arm is
        over the target, out of the source camera's view, until the approach."""
        if not wait and not self.io.detection_ready(detection_key):
            return None
        detection = self._wait_detection(detection_key, record)
        choice = self._choose(detection, attempts_by_object) if detection.result == "ok" \
            else None
        if choice is None:
            return "nothing"
        pick, seen = choice
        key = self.io.plan_cartesian(slot_q, self._approach_waypoints(pick, seen, detection),
                                     f"start=planned;via=above_source{self._blend()}")
        check = self._sense(self.io.now_s()) if not wait and seen is not None and \
            self.settings.approach_moved_m > 0 else None
        return PlannedPick(key, pick, seen, detection, check)

    def _moved_since_seen(self, ahead, record: PickRecord) -> bool:
        """Whether the later look of ``ahead`` (_look_ahead) saw its object's centre farther
        than approach_moved_m from where the look it was planned on saw it, or saw none of its
        name; written in the record. A later look that failed says nothing: the approach is
        taken, as it was without one."""
        seen = ahead.seen
        if ahead.check_key is None:
            return False
        later = self._wait_detection(ahead.check_key, record)
        if later.result == "error":
            record.next_approach_check = f"not checked: {later.reason}"
            return False
        moved = moved_m(seen, later.objects)
        record.next_approach_check = f"{1000 * moved:.1f} mm" if math.isfinite(moved) \
            else "gone"
        if moved <= self.settings.approach_moved_m:
            return False
        self.approaches_moved += 1
        record.add_note(f"approach from over the target not taken: a later look saw the "
                        f"{seen.name} {record.next_approach_check} from where the look it was "
                        "planned on saw it; back over the source bin, to look again")
        return True

    def _approach_waypoints(self, pick, seen, detection) -> list:
        """Where the approach from over the target comes down to: just above the pick (its
        pre pose), or, where another seen object's top is within approach_clearance_m of that
        height, above that first and then straight down to it. The planner keeps the tool no
        lower than the first point on the joint move there, and knows nothing of the objects."""
        tops = [top_z_m(other) for other in detection.objects if other is not seen]
        clear_z_m = max(tops, default=-np.inf) + self.settings.approach_clearance_m
        if clear_z_m <= pick["pre"][2, 3]:
            return [pick["pre"], pick["contact"]]
        high = pick["pre"].copy()
        high[2, 3] = clear_z_m
        return [high, pick["pre"], pick["contact"]]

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
                ahead = PlannedPick(self._request_descend(above_source, pick), pick, seen,
                                    detection)
            else:
                ahead = "nothing"
        else:
            ahead = "empty"
        io.wait_arrival(back)
        self.motion_intervals.append((started, io.now_s(), "return"))
        record.ideal_s += back.ideal_duration_s
        return ahead

    # --- placing ----------------------------------------------------------------------------
    def _choose_spot(self, record, named, box, footprint, seen, chosen: list,
                     keep_free_m=None) -> None:
        """Where the object held in ``box`` goes (``_place_spot``, from the target's latest
        look if it is in), appended to ``chosen`` and written in the record."""
        # The first placement waits for the target's first look (asked for a pick earlier:
        # it is in by now); later ones take the latest look that is in.
        first = self._placement_pending is not None and self._placement_pending[0].index == 0
        self._check_placement(wait=first)
        spot = self._place_spot(named, box, footprint, keep_free_m)
        chosen.append(spot)
        record.place_spot = "{} {:+.3f} {:+.3f} turn {:+.0f} deg support {}; held {}; {} let " \
            "go since the target's last look; floor kept for {}".format(
                spot.slot, *spot.xy_world, math.degrees(spot.turn_rad),
                "unknown" if spot.support_z_m is None else f"{spot.support_z_m:.3f}",
                "{:.3f} x {:.3f} x {:.3f} m".format(*footprint[:2], box[2]) if seen
                else "unmeasured", len(self._unseen_placements),
                "none" if keep_free_m is None else "{:.3f} x {:.3f} m".format(*keep_free_m))

    def _place_spot(self, named, box, footprint=None, keep_free_m=None) -> PlaceChoice:
        """Where the object held in ``box`` (extents in tool axes; ``footprint`` its outline:
        length, width, yaw from the tool's x; None: the box's) goes: task_node.placement's
        lowest, flattest spot inside the walls on the pile the target camera last saw plus what
        was let go since, leaving room on the floor for ``keep_free_m`` where it can. Before
        the first look, over the slot under which the least footprint was placed (no pile
        height known)."""
        slots = sorted(n for n in named if n.startswith("above_target"))
        settings = self.settings
        footprint = footprint or (box[0], box[1], 0.0)
        if self._target_heights is not None:
            choice = choose_place(
                self._target_heights, self._unseen_placements,
                {n: self.io.tool_pose(named[n]) for n in slots}, footprint[:2],
                self._target_inner_size_m(), settings.place_wall_margin_m,
                settings.place_reach_m, settings.target_rim_z_m, height_m=box[2],
                high_wall_margin_m=settings.place_high_wall_margin_m,
                footprint_yaw_rad=footprint[2], keep_free_m=keep_free_m)
            if choice is not None:
                return choice
        slot = min(slots, key=lambda n: self._placed_area.get(n, 0.0))
        return PlaceChoice(slot, self.io.tool_pose(named[slot])[:2, 3].copy(), None)

    def _target_inner_size_m(self) -> tuple[float, float]:
        """The target bin's inner length and width placements keep inside (less their wall
        margin): as perception measured them (within 6 mm), else the smallest the cell allows.
        With the smallest, seed 10's target (0.44 x 0.32 m) lost 3 cm each way: past a tea
        box, no floor was left that kept the shoe box's room, so a cereal box went down askew
        in the middle (the cup's turn spared), the shoe box onto it, tilted, and the jar set
        on the shoe box rolled out of the bin."""
        measured = self.io.measured_bin_pose("target")
        if measured is None:
            return self.settings.target_inner_size_m
        return float(measured.inner_size_m[0]), float(measured.inner_size_m[1])

    def _request_place(self, above_source, spot: PlaceChoice, named, held, height_m,
                       pace: str = "", transfer_from=None, footprint_m=None,
                       when_needed: bool = False):
        """Transfer to ``spot``'s slot (from ``transfer_from``, where a raised lift ends, else
        from above the source bin), the lowerings there (to its position, the object's bottom
        just above the pile; in case that is refused, just above the rim; and then straight
        down over the slot) and the return (planner keys). To the spot on one line from the
        slot where that line keeps the held object (``footprint_m``: its outline) clear of the
        pile, else to over the spot first and straight down from there
        (placement.straight_down_from_z). With ``when_needed`` (sequential mode), the
        lowerings and the return are not asked for yet: each is a callable that asks for it
        and returns its key (``_asked``), so nothing is planned that is not waited for."""
        io, settings = self.io, self.settings
        over_slot = io.tool_pose(named[spot.slot])
        rim_bottom_z = settings.target_rim_z_m + settings.place_clearance_m
        # Just above the support, also where the pile stands above the rim: lowered to the
        # rim there, the object was driven into the pile, and pressed onto its slopes the cup
        # let go (then the object bounced off the pile and out of the bin).
        bottom_z = rim_bottom_z if spot.support_z_m is None else \
            spot.support_z_m + PILE_CLEARANCE_M
        # (tool xy, bottom z, turn, at the spot)
        lowerings = [(spot.xy_world, bottom_z, spot.turn_rad, True)]
        if rim_bottom_z > bottom_z + 0.01:
            lowerings.append((spot.xy_world, rim_bottom_z, spot.turn_rad, True))
        if np.linalg.norm(spot.xy_world - over_slot[:2, 3]) > 1e-3 or spot.turn_rad:
            lowerings.append((over_slot[:2, 3], max(bottom_z, rim_bottom_z), 0.0, False))
        place_keys = []
        for xy, bottom_z, turn_rad, at_spot in lowerings:
            low = turned_about_z(over_slot, turn_rad)
            low[:2, 3] = xy
            low[2, 3] = min(over_slot[2, 3], bottom_z + height_m)
            path = [low]
            over_z = None if not at_spot or footprint_m is None or \
                self._target_heights is None else straight_down_from_z(
                    self._target_heights, self._unseen_placements, over_slot, spot,
                    footprint_m[:2], height_m, low[2, 3], settings.target_rim_z_m,
                    PILE_CLEARANCE_M)
            if over_z is not None:
                over = low.copy()
                over[2, 3] = over_z
                path = [over, low]
            place_keys.append(functools.partial(io.plan_cartesian, named[spot.slot], path,
                                                f"held={held};start=planned{pace}"))
        if not when_needed:  # asked for in this order: the planner answers in order
            place_keys = [ask() for ask in place_keys]
        transfer_key = self._request_transfer(
            above_source if transfer_from is None else transfer_from, spot, named, pace)
        return_key = functools.partial(io.plan_joint, named[spot.slot], above_source,
                                       "start=planned")
        return transfer_key, place_keys, return_key if when_needed else return_key()

    def _request_transfer(self, start_q, spot: PlaceChoice, named, pace: str = ""):
        return self.io.plan_joint(start_q, named[spot.slot],
                                  f"held=envelope;start=planned{pace}")

    def _lift_raise_m(self, seen, detection, bottom_z_m: float) -> float:
        """How much higher than above the source bin the lift must end for the held object,
        its bottom then at ``bottom_z_m``, to clear every other object seen there by
        lift_clearance_m (0: no higher; at most max_lift_raise_m)."""
        if seen is None:
            return 0.0
        tops = [top_z_m(other) for other in detection.objects if other is not seen]
        need = max(tops, default=-np.inf) + self.settings.lift_clearance_m - bottom_z_m
        return float(min(need, self.settings.max_lift_raise_m)) if need > 0.0 else 0.0

    # --- choices ----------------------------------------------------------------------------
    def _choose(self, detection, attempts_by_object):
        """Perception's best pick on an object that has not failed too often, with the object
        it is on; first one that has not failed since an object last came out of the bin
        (task_node.attempts), and of those first one on an object no other seen object lies
        on (grasp.resting_on; counted in ``put_after_resting`` where that changed the pick).
        None where nothing is left, or, while a stir is left, where every pick's object has
        another lying on it (``under_resting_put_off``; the stir's targets are those)."""
        allowed = []
        self.left_out_last_look = []
        # the objects of those left out for their failed attempts or put off as out of reach
        self.stuck_last_look = []
        for pick_pose in detection.picks:
            seen = object_at(pick_pose, detection.objects)
            name = seen.name if seen else None
            failures = attempts_by_object.failures(pick_pose, name)
            if failures >= self.settings.max_attempts_per_object:
                self.left_out_last_look.append(
                    f"{name or 'unknown'}: {failures} failed attempts or out of reach")
                if seen is not None:
                    self.stuck_last_look.append(seen)
                continue
            pick = self._pick_poses(pick_pose)
            if attempts_by_object.repeats_unsealed(pick_pose, name):
                # The pick that found no seal, unchanged: the retries it took (a relief, a
                # move off a wall) are taken again, and the cup finds none again. Left for
                # the pile to move it (another pick, or a stir aimed at it).
                self.same_unsealed_left += 1
                self.left_out_last_look.append(
                    f"{name or 'unknown'}: the same pick found no seal last time")
                if seen is not None:
                    self.stuck_last_look.append(seen)
                continue
            held = self._unholdable(seen, pick["contact"])
            if held is not None:
                self.left_out_last_look.append(
                    f"{name}: the cup could not hold it still there ({held['still_load_n']} N "
                    f"> {held['limit_n']} N, cup tilted {held['tilt_deg']} deg)")
                continue
            beyond_m = self._beyond_reach_m(pick_pose, pick)
            if beyond_m > REACH_DOUBT_M and len(self.stir_records) < self.settings.max_stirs:
                # Not asked for: the planner would refuse it, a failed attempt, and the pile
                # must change first (another object out, or a stir moves it). Once no stir is
                # left, the planner is asked (it has the last word).
                self.out_of_reach_put_off += 1
                if seen is not None:
                    self.stuck_last_look.append(seen)
                self.left_out_last_look.append(
                    f"{name or 'unknown'}: out of the arm's reach at every approach tilt (its "
                    f"wrist {1000 * beyond_m:.0f} mm outside where the arm can put it)")
                continue
            clearance_m = self._wall_clearance_m(pick, seen) \
                if len(self.stir_records) < self.settings.max_stirs else math.inf
            if clearance_m < self.settings.wall_padding_m:
                # Not asked for, as out of reach above: the planner would refuse it against
                # the wall, a failed attempt. Another object out, or a stir, moves it first.
                self.against_wall_put_off += 1
                if seen is not None:
                    self.stuck_last_look.append(seen)
                self.left_out_last_look.append(
                    f"{name or 'unknown'}: the tool within {1000 * clearance_m:.1f} mm of the "
                    f"source bin's wall at every approach (the planner keeps "
                    f"{1000 * self.settings.wall_padding_m:.0f})")
                continue
            deferred = attempts_by_object.deferred(pick_pose, name)
            lying = [] if seen is None else resting_on(
                seen, detection.objects, RESTING_GROWN_M, RESTING_GAP_M)
            bearing = bool(lying)
            allowed.append((deferred, bearing, len(allowed), pick, seen, lying))
            if not deferred and not bearing:
                break  # none after it comes first
        if not allowed:
            return None
        # Not failed since an object last came out first; of those, one with nothing lying
        # on it first: lifted, the others go up with it or fall where it lay.
        chosen = min(allowed, key=lambda c: c[:3])
        seen, lying = chosen[4], chosen[5]
        if all(c[1] for c in allowed) and len(self.stir_records) < self.settings.max_stirs:
            # Every pick left has something lying on its object (so what lies on top has no
            # pick that could come first): none is asked for while a stir is left (the look
            # finds nothing pickable, and the stir pushes what lies on the first). Taken, the
            # cup met the one on top, or the object under it rolled: seeds 1036 (a jar leaning
            # on a lying can) and 1063 (a soap bar on its side on a lying can) found no seal on
            # the can in every 1000-pick soak, each as the scene's last pick but one.
            self.under_resting_put_off += 1
            self.stuck_last_look = lying
            self.left_out_last_look.append(
                f"{seen.name}: {', '.join(o.name for o in lying)} lying on it")
            return None
        if chosen is not min(allowed, key=lambda c: (c[0], c[2])):
            self.put_after_resting += 1
        return chosen[3], seen

    def _seek(self, pick, at_contact_q, record: PickRecord) -> np.ndarray | None:
        """A cup without a seal at the end of its descend (``at_contact_q`` within SEEK_AT_END_M
        of the pick's pressed contact) moved on along its axis ``seek_step_m`` at a time, up to
        ``seek_m`` beyond that contact, until the vacuum says it sealed, a step stops short
        (the cup met something it does not seal on) or a step cannot be planned (the bin's
        floor, a joint limit) or run. Returns where the arm then rests, or None where it did
        not move on. The suction stays on throughout; the pick's note says how it went."""
        settings, io = self.settings, self.io
        contact = pick["contact"]
        at_world = io.tool_pose(at_contact_q)
        if settings.seek_m <= 0.0 or settings.seek_step_m <= 0.0 or \
                float(np.linalg.norm(contact[:3, 3] - at_world[:3, 3])) > SEEK_AT_END_M:
            return None
        self.seeks += 1
        steps = max(1, round(settings.seek_m / settings.seek_step_m))
        q, moved_m, why = at_contact_q, 0.0, "nothing met"
        for step in range(1, steps + 1):
            goal = along_tool_z(contact, step * settings.seek_m / steps)
            plan = self._wait_plan(io.plan_cartesian(
                q, [goal], f"start=planned;speed={settings.seek_speed:g}"), record, "seek")
            if plan.failed:
                why = f"step {step} not planned: {plan.reason}"
                break
            q = self._run_into_contact(plan, "seek", record, None)
            reached = io.tool_pose(q)
            moved_m = float((reached[:3, 3] - contact[:3, 3]) @ contact[:3, 2])
            if io.wait_vacuum(True, settings.seek_wait_s):
                self.sealed_by_seek += 1
                record.add_note(f"sealed {1000 * moved_m:.0f} mm on along the cup's axis "
                                f"past the descend's end (step {step} of {steps})")
                return q
            if float(np.linalg.norm(goal[:3, 3] - reached[:3, 3])) > SEEK_AT_END_M:
                # (or the driver refused its start: then the arm stands where it stood)
                why = f"step {step} stopped {1000 * moved_m:.0f} mm on, on something it does " \
                    "not seal on"
                break
        if q is at_contact_q:
            record.add_note(f"sought on along the cup's axis: {why}")
            return None
        record.add_note(f"sought {1000 * moved_m:.0f} mm on along the cup's axis without a "
                        f"seal: {why}")
        return q

    def _unsealed(self, pick, at_contact_q, detection) -> str:
        """Where a cup that found no seal stood against its pick, for the report: stopped
        short of the descend's end, it met something first (another object, a wall, an edge);
        at the end, nothing was under the lip where the look saw the face."""
        contact = pick["contact"]
        stood = self.io.tool_pose(at_contact_q)
        short_m = float((contact[:3, 3] - stood[:3, 3]) @ contact[:3, 2])
        x, y, z = contact[:3, 3]
        seen_s = getattr(detection, "image_stamp_s", None)
        short_mm = round(1000 * short_m)
        stopped = "at" if short_mm == 0 else f"{short_mm} mm short of" if short_mm > 0 else \
            f"{-short_mm} mm past"
        return (f"no seal: the cup stopped {stopped} the descend's end at ({x:.3f}, {y:.3f}, "
                f"{z:.3f}) m, tilted {tilt_from_down_deg(contact):.1f} deg"
                + ("" if seen_s is None else f", the face seen in the frame of {seen_s:.3f} s"))

    def _beyond_reach_m(self, pick_pose_world, usual) -> float:
        """How far outside the arm's reach (``reach``: its wrist centre's shell) the pick's
        contact or approach start lies at the best of the approach tilts the task may ask for
        (``usual``, the pick's poses at the usual relief, and ``reach_tilt_reliefs_deg``) [m];
        0 or less: within it at one (and always where no reach is known)."""
        if self.reach is None:
            return 0.0
        tilts = [usual, *(self._pick_poses(pick_pose_world, relief_deg=relief)
                          for relief in self.settings.reach_tilt_reliefs_deg)]
        return min(max(self.reach.beyond_m(poses["contact"]), self.reach.beyond_m(poses["pre"]))
                   for poses in tilts)

    def _unholdable(self, seen, contact_world: np.ndarray) -> dict | None:
        """Where the cup, sealed at ``contact_world``, could not hold ``seen`` still with the
        share of its holding force ``max_still_load_share``: the record of that pick, also kept
        in ``unholdable_picks``. None where it could (an uncatalogued object too)."""
        load_n = self._still_load_n(seen, contact_world)
        if self._holds_still(load_n):
            return None
        limit_n = self._still_load_limit_n()
        held = {"t_s": self.io.now_s(), "object_name": seen.name,
                "still_load_n": round(load_n, 1), "limit_n": round(limit_n, 1),
                "tilt_deg": round(tilt_from_down_deg(contact_world), 1)}
        self.unholdable_picks.append(held)
        return held

    def _still_load_limit_n(self) -> float:
        """The most a held object may put on the cup at rest (``max_still_load_share``) [N]."""
        return self.settings.max_still_load_share * self.settings.cup_holding_force_n

    def _holds_still(self, load_n: float | None) -> bool:
        """Whether the cup holds a still load of ``load_n`` (None: not catalogued, taken)."""
        return load_n is None or load_n <= self._still_load_limit_n()

    def _still_load_n(self, seen, contact_world: np.ndarray) -> float | None:
        """grasp.still_load_n of ``seen`` sealed at ``contact_world`` (None: not catalogued)."""
        mass_kg = dict(self.settings.object_masses_kg).get(seen.name) if seen else None
        if mass_kg is None:
            return None
        return still_load_n(mass_kg, centre_in_tool(seen, contact_world),
                            world_up_in_tool(contact_world),
                            self.settings.cup_radius_m, self.settings.cup_shear_friction)

    def _pick_poses(self, pick_pose_world, relief_deg: float | None = None,
                    seen_world=None, approach_m: float | None = None):
        """The poses of a pick at ``pick_pose_world``: "contact" (pressed), "pre" (``approach_m``
        back along the cup's axis; default ``TaskSettings.approach_m``), "up" (the lift's end)
        and the poses it is known by ("pose", "seen")."""
        approach_m = self.settings.approach_m if approach_m is None else approach_m
        current = self.io.tool_pose(self.io.named()["above_source"])
        upright = toward_vertical(pick_pose_world, self.settings.approach_tilt_relief_deg
                                  if relief_deg is None else relief_deg)
        contact = keep_yaw(upright, current)
        contact = tilted_from_walls(contact, pick_pose_world, self.io.bin_pose("source"),
                                    self.settings.wall_tilt_within_m,
                                    self.settings.wall_tilt_deg, self.settings.wall_tilt_level_deg)
        pressed = along_tool_z(contact, self.settings.press_m)
        # The lift leaves straight up, not back along a tilted cup's axis: the bin's walls are
        # vertical, and backing out along the axis drove a held box leaning on a wall into it
        # (a shoe box in the soak, pressed on the wall with 100-200 N all the way up and torn
        # off where its edge slipped over the rim). Straight up still comes off any support
        # that is less steep than a wall.
        up = pressed.copy()
        up[2, 3] += self.settings.approach_m
        # "seen": the pick as perception offered it (``seen_world``; by default the pose),
        # which the attempt counts know it by (a retry moved off a wall asks for another
        # "pose", the same pick to them)
        seen = pick_pose_world if seen_world is None else seen_world
        return {"pose": pick_pose_world, "seen": seen, "contact": pressed,
                "pre": along_tool_z(contact, -approach_m), "up": up}

    def _while_descending(self, choose, lifts: list, lift_path, pace: str,
                          until_s: float, suction_after_s: float = 0.0) -> None:
        started_s = self.io.now_s()  # the descend is under way
        if choose is not None:
            choose()
        if suction_after_s:
            self._suction_on_into(suction_after_s, started_s)
        lifts.extend(self._lifts_without_held(lifts, lift_path, pace, until_s))

    def _suction_on_after_s(self, descend, above_source) -> float:
        """How long into ``descend`` the suction goes on (``suction_on_after_s``)."""
        path_q = getattr(descend, "path_q", None)
        if path_q is None or len(path_q) < 2:
            return 0.0
        times_s = [time_to_seconds(p.time_from_start) for p in descend.msg.points]
        tips_world = np.array([self.io.tool_pose(q)[:3, 3] for q in path_q])
        return suction_on_after_s(times_s, tips_world, self.io.tool_pose(above_source)[:3, 3])

    def _suction_on_into(self, after_s: float, started_s: float | None = None) -> None:
        """The suction on ``after_s`` into a move begun at ``started_s`` (None: now)."""
        io = self.io
        io.wait_until((io.now_s() if started_s is None else started_s) + after_s)
        io.set_suction(True)

    def _lifts_without_held(self, lifts, lift_path, pace: str, until_s: float) -> list:
        """While the arm descends: once the first lift planned with the held body is refused
        (until ``until_s`` at most), the same lifts without it, asked for at once, so they are
        there at contact. A held object perceived a few mm into a wall made its lift fail
        (23 of 45 picks in a 4-seed bench); the lift without it was planned only after the
        seal, and the arm waited for it (0.16 s a pick)."""
        io = self.io
        first_key = lifts[0][1]
        while io.plan_outcome(first_key) is None and io.now_s() < until_s:
            io.wait_until(min(io.now_s() + LIFT_VERDICT_POLL_S, until_s))
        if io.plan_outcome(first_key) is not False:
            return []
        return [(q, io.plan_cartesian(q, lift_path, f"start=planned{pace}"), False)
                for q, _, held in lifts if held]

    def _configuration_at(self, plan, pose_world: np.ndarray) -> np.ndarray | None:
        """Where ``plan``'s path passes nearest ``pose_world``'s position: between the two
        nearest of its points, interpolated in joint space (points 20 ms apart, slow near the
        end of a descend). None when the plan carries no path or passes farther than 2 mm."""
        path_q = getattr(plan, "path_q", None)
        if path_q is None or len(path_q) < 2:
            return None
        target = np.asarray(pose_world, dtype=float)[:3, 3]
        tips = np.array([self.io.tool_pose(q)[:3, 3] for q in path_q])
        best, best_m = None, PASSES_WITHIN_M
        for a in range(len(path_q) - 1):
            segment = tips[a + 1] - tips[a]
            length_sq = float(segment @ segment)
            t = 0.0 if length_sq == 0.0 else float(np.clip(
                (target - tips[a]) @ segment / length_sq, 0.0, 1.0))
            distance_m = float(np.linalg.norm(tips[a] + t * segment - target))
            if distance_m <= best_m:
                best, best_m = path_q[a] + t * (path_q[a + 1] - path_q[a]), distance_m
        return best

    def _descend_again(self, descend, pick, above_source, record, seen=None, detection=None):
        """After a descend that could not be planned: where the line from above_source ran
        into a joint limit or a jump, a joint move onto the pick's first waypoint in another
        posture of the arm and straight down from there (the planner's ``via`` does that
        where its line cannot), then the approach shortened (``short_approach_m``); then, for
        those refusals and for the tool's extrusion or cup against a wall (``RELIEF_HELPS``),
        the face approached closer to vertical (``reach_tilt_reliefs_deg``, each in turn,
        each with the shortened approach after it where the refusal was one of reach), where
        that changes the pose. Returns the last descend tried and its pick; the retry that
        planned it is kept in ``record.descend_retry``.

        The cup is not turned about its axis (until this stop it was, 90, -90 and 180 deg,
        where the extrusion touched a wall): extrusion and cup are cylinders on that axis,
        so a turn moves neither, and in the 300- and 600-pick soaks since 22c7760 no turn
        planned a descend; each cost three planning requests while the arm waited."""
        settings = self.settings
        if _reach_refused(descend):
            waypoints = self._approach_waypoints(pick, seen, detection) \
                if detection is not None else [pick["pre"], pick["contact"]]
            other_posture = self._wait_plan(self.io.plan_cartesian(
                above_source, waypoints, f"start=planned;via=above_source{self._blend()}"),
                record, "descend")
            if not other_posture.failed:
                record.descend_retry = "other posture"
                return other_posture, pick
            shortened = self._shorter_approach(pick, above_source, record)
            if shortened is not None:
                return shortened
        if not any(mark in descend.reason for mark in RELIEF_HELPS):
            return descend, pick
        shifted, pick_seen = "", pick["seen"]
        if SOURCE_WALL_MARK in descend.reason and seen is not None:
            moved = self._wall_shifted(pick, seen)
            if moved is not None:
                shifted, pick = f"wall shift {1000 * moved[1]:.0f} mm", moved[0]
                descend = self._wait_plan(self._request_descend(above_source, pick), record,
                                          "descend")
                if not descend.failed:
                    record.descend_retry = shifted
                    return descend, pick
        before = self._pick_poses(pick["pose"])  # as first asked for: no turn, the usual relief
        for relief_deg in settings.reach_tilt_reliefs_deg:
            if relief_deg <= settings.approach_tilt_relief_deg:
                continue
            relieved = self._pick_poses(pick["pose"], relief_deg=relief_deg,
                                        seen_world=pick_seen)
            if np.allclose(relieved["contact"], before["contact"], atol=1e-6):
                break  # the face is level at the relief before: no more changes it
            pick = before = relieved
            descend = self._wait_plan(self._request_descend(above_source, pick), record,
                                      "descend")
            retry = ", ".join(filter(None, (shifted, f"reach relief {relief_deg:g} deg")))
            if not descend.failed:
                record.descend_retry = retry
                break
            if _reach_refused(descend):
                shortened = self._shorter_approach(pick, above_source, record, relief_deg,
                                                   retry)
                if shortened is not None:
                    return shortened
        return descend, pick

    def _wall_shifted(self, pick, seen):
        """``pick`` moved along its face away from the source bin's walls
        (grasp.shifted_from_walls), and how far [m]; None where it moved less than
        WALL_SHIFT_MIN_M, or where the cup could not hold the object still there (off centre,
        the peel grows)."""
        settings = self.settings
        moved_pose, shift_m = shifted_from_walls(
            pick["pose"], seen, self.io.bin_pose("source"), settings.wall_shift_within_m,
            settings.cup_radius_m, settings.wall_shift_margin_m, settings.wall_shift_max_m)
        if shift_m < WALL_SHIFT_MIN_M:
            return None
        moved = self._pick_poses(moved_pose, seen_world=pick["seen"])
        if not self._holds_still(self._still_load_n(seen, moved["contact"])):
            return None
        return moved, shift_m

    def _wall_clearance_m(self, usual, seen) -> float:
        """How far the tool clears the source bin's walls (``walls``) over the approach of the
        poses the task would ask for after a refusal against them (``_descend_again``):
        ``usual`` (the pick's poses at the usual relief), moved off the walls, and at each of
        ``reach_tilt_reliefs_deg``, in that order. The first that clears them by
        ``wall_padding_m`` or more ends the search (its clearance is returned), else the most
        of them [m]; infinite where no walls are known."""
        if self.walls is None:
            return math.inf
        bin_pose = self.io.bin_pose("source")
        best_m = -math.inf
        for poses in self._wall_retry_poses(usual, seen):
            best_m = max(best_m, self.walls.along_approach_m(poses["pre"], poses["contact"],
                                                             bin_pose))
            if best_m >= self.settings.wall_padding_m:
                break
        return best_m

    def _wall_retry_poses(self, usual, seen):
        """The poses ``_descend_again`` asks for, one by one, after a descend refused against
        the source bin's wall: ``usual``, moved off the walls, then each reach relief."""
        yield usual
        base = usual
        moved = self._wall_shifted(usual, seen) if seen is not None else None
        if moved is not None:
            yield moved[0]
            base = moved[0]
        before = self._pick_poses(base["pose"])
        for relief_deg in self.settings.reach_tilt_reliefs_deg:
            if relief_deg <= self.settings.approach_tilt_relief_deg:
                continue
            relieved = self._pick_poses(base["pose"], relief_deg=relief_deg)
            if np.allclose(relieved["contact"], before["contact"], atol=1e-6):
                return  # the face is level at the relief before: no more changes it
            yield relieved
            before = relieved

    def _shorter_approach(self, pick, above_source, record, relief_deg: float | None = None,
                          before: str = ""):
        """``pick`` asked for again with its approach along the cup's axis shortened to
        ``short_approach_m`` (the pre pose nearer the face: the line from above_source ends
        less far out, or less folded in, than at the usual approach), for a descend refused as
        out of reach or for a joint jump; at ``relief_deg`` (None: the usual relief). Returns
        (descend, pick) where that planned, else None; the retry is kept in
        ``record.descend_retry``, after ``before`` (the retries it was asked on)."""
        short_m = self.settings.short_approach_m
        if not 0.0 < short_m < self.settings.approach_m:
            return None
        short = self._pick_poses(pick["pose"], relief_deg=relief_deg, seen_world=pick["seen"],
                                 approach_m=short_m)
        descend = self._wait_plan(self._request_descend(above_source, short), record,
                                  "descend")
        if descend.failed:
            return None
        record.descend_retry = ", ".join(
            filter(None, (before, f"short approach {1000 * short_m:.0f} mm")))
        return descend, short

    def _request_descend(self, above_source, pick):
        return self.io.plan_cartesian(above_source, [pick["pre"], pick["contact"]],
                                      f"start=planned{self._blend()}")

    def _blend(self) -> str:
        """The option that rounds the corner just above the pick (approach and lift)."""
        blend_m = self.settings.corner_blend_m
        return f";blend_m={blend_m:.4f}" if blend_m > 0.0 else ""


def suction_on_after_s(times_s, tips_world, above_source_xyz_world,
                       near_m: float = SUCTION_ON_NEAR_M) -> float:
    """How long into a descend (its points' times ``times_s`` [s], the tool's positions there
    ``tips_world`` (N, 3) [m]) the suction goes on: at its start where it starts within
    ``near_m`` of above_source; otherwise (an approach from over the target slot) at its first
    point half as far from above_source as its start, out over the bins' gap, with the rest of
    the approach to build the vacuum. Switched on over the target, at the approach's start,
    the cup caught the object it had just let go on a high pile there (0.5 s after the
    release), dragged it to the source bin at 276 N and knocked another out of the target
    bin (once in the 1000-pick soak at f424709)."""
    distances_m = np.linalg.norm(np.asarray(tips_world, dtype=float)
                                 - np.asarray(above_source_xyz_world, dtype=float), axis=1)
    if distances_m[0] <= near_m:
        return 0.0
    halfway = np.flatnonzero(distances_m <= 0.5 * distances_m[0])
    index = int(halfway[0]) if len(halfway) else int(np.argmin(distances_m))
    return float(times_s[index])


def _reach_refused(descend) -> bool:
    """Whether the planner refused ``descend`` as out of reach or for a joint jump."""
    return OUT_OF_REACH in descend.reason or JOINT_JUMP in descend.reason


def _name(record: PickRecord) -> str | None:
    """The name of the object a pick was made on, for the attempt counts (None: not known)."""
    return None if record.object_name in ("", "unknown") else record.object_name


def push_inside(through_xy, direction_xy, back_m: float, ahead_m: float, bin_pose,
                clear_m: float) -> tuple[float, float] | None:
    """How far back and ahead of ``through_xy`` a push along the unit ``direction_xy`` (world,
    [m]) may run, ``back_m`` and ``ahead_m`` cut to where the tool keeps ``clear_m`` from each
    inner wall of ``bin_pose``; None where the cut push would not start at or behind
    ``through_xy`` or would not reach past it by STIR_MIN_AHEAD_M. A push the planner found
    against a wall (its 3 mm padding) was refused whole: in seeds 1041 and 1051 of every
    1000-pick soak, all the stirs at an object in a corner near the arm's base, and the
    object was left in the bin."""
    point = bin_pose.in_bin((*through_xy, 0.0))[:2]
    direction = bin_pose.matrix[:2, :2].T @ np.asarray(direction_xy, dtype=float)
    half = np.asarray(bin_pose.inner_size_m[:2], dtype=float) / 2 - clear_m
    if np.any(half <= 0.0):
        return None
    low, high = -math.inf, math.inf  # the push's parameter along direction inside the box
    for axis in range(2):
        if abs(direction[axis]) < 1e-9:
            if abs(point[axis]) > half[axis]:
                return None
            continue
        ends = sorted(((-half[axis] - point[axis]) / direction[axis],
                       (half[axis] - point[axis]) / direction[axis]))
        low, high = max(low, ends[0]), min(high, ends[1])
    back, ahead = min(back_m, -low), min(ahead_m, high)
    if back < 0.0 or ahead < STIR_MIN_AHEAD_M:
        return None
    return float(back), float(ahead)


def stir_target(objects: list, stirs_before: int):
    """The object the next stir pushes: the highest seen first, and at each later stir of the
    run the next one down (cycling). Each stir used to go through the highest, the same object
    each time: where that push freed nothing, the run stopped after three with the same
    objects unpickable (a tea box tilted 70 deg, a soap bar by a wall)."""
    ordered = sorted(objects, key=lambda o: -float(o.pose_world[2, 3]))
    return ordered[stirs_before % len(ordered)]


def _asked(key_or_ask) -> str:
    """A planner key, asking for the plan first where it is a callable that does
    (``_request_place(when_needed=True)``)."""
    return key_or_ask() if callable(key_or_ask) else key_or_ask


