"""Simulated vacuum gripper: seal detection by ray tests around the cup lip, load-limited hold.

A seal forms only when suction is on and at least ``seal_rim_fraction`` of the rays cast around
the lip (over the bellows' compliance range) hit the same catalogued object, on a surface the
lip can conform to: the plane through the hit points is within ``seal_max_tilt_deg`` of square
to the cup axis, and no hit is farther from that plane than half the compliance. A bellows lip
follows gentle curvature (a can's side: 2.6 mm of sag across the lip) but not an edge or a
steep face. The object is then held by a fixed
constraint at the pose it already has (nothing is moved to the cup). The hold breaks when the
load the cup must carry exceeds ``max_holding_force_n``:

    load = max(pull, 0) + |shear| / CUP_SHEAR_FRICTION + |peel moment| / cup_radius

where pull is the force along the cup axis, shear the force across it and the peel moment the
moment about the lip centre, all of m (a - g) at the object's centre of mass. ``slip_probability``
makes a sealed hold fail at a random moment in its first seconds, for fault tests; the object
that slipped does not seal again until the suction is switched off.

While the cup presses the held object onto another body it touches (the hold constraint
pushes the object along the cup axis), the cup carries no load: the object's acceleration
then comes from that contact as much as from the cup, and a compressed bellows does not tear
off. An object held back by what it touches (pinned) is still judged by its acceleration
alone, which is low until it breaks free: the constraint's pull is not counted (counted,
light boxes that had held tore off at 40-55 N, in a 300-pick soak at f706ee9).

The constraint itself transmits at most HOLD_FORCE_FACTOR x the holding force. Pressed harder
onto a pile (the task lowers a held object into contact), the cup gives way, as a bellows does,
instead of driving the object into what lies under it: with 2000 N it pushed objects through
the 1 cm bin floor, and the pile burst out of the bin at 1 to 2 m/s when the cup let go.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
import pybullet

from cell_core.end_effectors import SuctionCupDescription
from cell_core.poses import invert, matrix_from_xyz_quat, xyz_quat_from_matrix
from sim_bridge_node.world import GRAVITY_M_S2, SimWorld

HOLD_FORCE_FACTOR = 4.0  # the hold constraint's force limit, in holding forces [1]

CUP_SHEAR_FRICTION = 0.5
RAY_COUNT = 16
RAY_RADIUS_FRACTION = 0.85
AXIS_PROBE_M = 0.3  # a cup without a seal looks this far on along its axis for what was there
ACCELERATION_FILTER_S = 0.02
SLIP_WINDOW_S = (0.3, 2.0)


class HoldEnd(enum.Enum):
    RELEASED = "released"
    OVERLOAD = "overload"
    SLIP = "slip_injected"


@dataclass(frozen=True)
class HoldRecord:
    """One hold, for evaluation: which object, from when, how it ended, and the largest load
    the cup carried (an overload ends above the holding force; a release shows the margin)."""

    object_index: int | None
    since_s: float
    end: HoldEnd
    peak_load_n: float
    # where the object's centre of mass was, in tool axes, when it sealed [m]: its distance
    # from the cup's axis is the lever of the peel moment
    centre_in_tool_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ended_s: float = float("nan")
    # where the lip centre was when it ended [m], and what the object touched then besides
    # the cup (``SimWorld.body_label``): an overload against a neighbour or a wall says so
    tool_xyz_world: tuple[float, float, float] = (float("nan"),) * 3
    touching: tuple[str, ...] = ()


@dataclass(frozen=True)
class SealProbe:
    """What the rim rays found: the body most of them hit, and the share that qualified."""

    body_id: int | None
    rim_fraction: float
    rays_on_body: int = 0  # lip rays that hit that body
    tilt_deg: float = 0.0  # the plane through their hits, from square to the cup axis [deg]
    off_plane_m: float = 0.0  # the farthest of those hits from that plane [m]


@dataclass(frozen=True)
class SealMiss:
    """For evaluation: the suction was on, and went off again, without a seal. ``best`` is
    the probe that came nearest one meanwhile (most of the lip qualified, then most rays on
    one object), ``tool_xyz_world`` where the lip centre was then."""

    since_s: float
    until_s: float
    best: SealProbe
    object_index: int | None
    tool_xyz_world: tuple[float, float, float]
    # Where no lip ray reached an object: the first body on the cup's axis ahead of the lip
    # centre, and how far on (within AXIS_PROBE_M; "" where none): an object lower than the
    # look saw it, or the floor where it was not there at all.
    ahead_label: str = ""
    ahead_m: float = float("nan")


def lip_plane(points_world: np.ndarray, axis: np.ndarray) -> tuple[float, float]:
    """The plane through the lip rays' hits: its tilt from square to ``axis`` [deg], and the
    farthest hit from it [m]."""
    centred = points_world - points_world.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    normal = vt[2]
    tilt_deg = float(np.degrees(np.arccos(np.clip(abs(float(normal @ axis)), 0.0, 1.0))))
    return tilt_deg, float(np.max(np.abs(centred @ normal)))


def lip_contact_fraction(points_world: np.ndarray, axis: np.ndarray, ray_count: int,
                         max_tilt_deg: float, conformance_m: float) -> float:
    """Share of the lip on one surface it can seal on: the rays' hit points (on one body)
    over ``ray_count``, or 0 when their plane is tilted more than ``max_tilt_deg`` from square
    to ``axis`` or a point lies more than ``conformance_m`` off that plane."""
    if len(points_world) < 3:
        return 0.0
    tilt_deg, off_plane_m = lip_plane(points_world, axis)
    if tilt_deg > max_tilt_deg or off_plane_m > conformance_m:
        return 0.0
    return len(points_world) / ray_count


def seal_miss_text(miss: SealMiss, drops, tool: SuctionCupDescription) -> str:
    """Why the cup found no seal while the suction was on, in words (the log's line)."""
    best = miss.best
    where = np.round(miss.tool_xyz_world, 3).tolist()
    head = f"suction on from sim {miss.since_s:.2f} to {miss.until_s:.2f} s without a seal"
    if best.body_id is None or miss.object_index is None:
        ahead = f"the first body on the cup's axis {miss.ahead_label}, " \
            f"{1000 * miss.ahead_m:.0f} mm on" if miss.ahead_label else \
            f"no body on the cup's axis within {1000 * AXIS_PROBE_M:.0f} mm"
        return f"{head}: no lip ray reached an object; the lip centre at {where} m as the " \
            f"suction went off, {ahead}"
    name = drops[miss.object_index].model_name if miss.object_index < len(drops) else "?"
    if best.rays_on_body < 3:
        why = "too few to lay a plane through"
    elif best.tilt_deg > tool.seal_max_tilt_deg:
        why = f"their surface tilted {best.tilt_deg:.1f} deg from square to the cup (the lip " \
            f"seals within {tool.seal_max_tilt_deg:.0f})"
    elif best.off_plane_m > tool.compliance_m / 2:
        why = f"a hit {1000 * best.off_plane_m:.1f} mm off their plane (the lip follows " \
            f"{500 * tool.compliance_m:.1f}: an edge or a step)"
    else:
        why = f"on a surface it seals on, {best.rim_fraction:.0%} of the lip (a seal needs " \
            f"{tool.seal_rim_fraction:.0%})"
    return f"{head}: at best {best.rays_on_body} of {RAY_COUNT} lip rays on object " \
        f"{miss.object_index} ({name}), {why}; the lip centre then at {where} m"


def object_poses_text(poses_world, drops) -> str:
    """Every object's pose, for the log line after a miss (evaluation: the pile rebuilt
    offline, to see what perception saw): "i name x y z qx qy qz qw" [m], "; " between."""
    parts = []
    for index, (position, quaternion) in enumerate(poses_world):
        name = drops[index].model_name if index < len(drops) else "?"
        numbers = " ".join(f"{v:.4f}" for v in (*position, *quaternion))
        parts.append(f"{index} {name} {numbers}")
    return "; ".join(parts)


class SuctionGripper:
    def __init__(self, world: SimWorld, tool: SuctionCupDescription, rng: np.random.Generator,
                 slip_probability: float = 0.0):
        self.world = world
        self.client = world.client
        self.tool = tool
        self.rng = rng
        self.slip_probability = slip_probability
        self.suction_on = False
        self.held_body: int | None = None
        self.last_hold_end: HoldEnd | None = None
        self.last_load_n = 0.0
        self.hold_log: list[HoldRecord] = []  # holds ended since the owner last took them
        self.miss_log: list[SealMiss] = []  # suction on and off without a seal, likewise
        self._now_s = 0.0
        self._on_since_s: float | None = None  # suction on, no seal yet since it went on
        self._best_probe: SealProbe | None = None
        self._best_tool_xyz = (0.0, 0.0, 0.0)
        self._constraint: int | None = None
        self._held_mass_kg = 0.0
        self._held_since_s = 0.0
        self._held_centre_in_tool_m = (0.0, 0.0, 0.0)
        self._peak_load_n = 0.0
        self._slip_at_s: float | None = None
        # An object that slipped off does not seal again until the suction is switched off:
        # it falls away from the cup, but the step after the slip it still lies under the
        # lip, and without this it sealed again at once (1 drop in 64 picks at 10 % slips).
        self._slipped_body: int | None = None
        self._previous_velocity: np.ndarray | None = None
        self._acceleration = np.zeros(3)

    @property
    def vacuum(self) -> bool:
        """True while the seal holds an object (the pressure-switch signal)."""
        return self.held_body is not None

    def set_suction(self, on: bool) -> None:
        if on and not self.suction_on:
            self._on_since_s, self._best_probe = self._now_s, None
        if not on and self.suction_on and self._on_since_s is not None:
            best = self._best_probe or SealProbe(None, 0.0)
            index = None if best.body_id is None else self.world.object_index(best.body_id)
            # No ray ever reached an object: where the cup is as the suction goes off (at the
            # end of its descend), not where it was when the suction came on.
            where = self._best_tool_xyz if best.body_id is not None else tuple(
                float(v) for v in self.world.tool_pose_world()[:3, 3])
            ahead = self._ahead_of_lip() if best.body_id is None else ("", float("nan"))
            self.miss_log.append(SealMiss(self._on_since_s, self._now_s, best, index, where,
                                          *ahead))
            self._on_since_s = None
        self.suction_on = on
        if not on:
            self._slipped_body = None
        if not on and self.held_body is not None:
            self._drop(HoldEnd.RELEASED)

    def _ahead_of_lip(self) -> tuple[str, float]:
        """The first body on the cup's axis from the lip centre, up to AXIS_PROBE_M on, and
        its distance [m] ("" and NaN: none)."""
        tool_pose = self.world.tool_pose_world()
        start = tool_pose[:3, 3]
        end = start + AXIS_PROBE_M * tool_pose[:3, 2]
        body, _, fraction, *_ = self.client.rayTestBatch([start.tolist()], [end.tolist()])[0]
        if body < 0:
            return "", float("nan")
        return self.world.body_label(body), float(fraction) * AXIS_PROBE_M

    def probe_seal(self) -> SealProbe:
        """Cast rays parallel to the cup axis around the lip, over the compliance range."""
        tool_pose = self.world.tool_pose_world()
        axis = tool_pose[:3, 2]
        angles = np.linspace(0.0, 2 * np.pi, RAY_COUNT, endpoint=False)
        radius = self.tool.cup_radius_m * RAY_RADIUS_FRACTION
        rim = (tool_pose[:3, 3] + radius * (np.cos(angles)[:, None] * tool_pose[:3, 0]
                                            + np.sin(angles)[:, None] * tool_pose[:3, 1]))
        reach = self.tool.compliance_m
        starts = rim - axis * (reach * 0.98)
        ends = rim + axis * reach
        hits = self.client.rayTestBatch(starts.tolist(), ends.tolist())
        bodies = [h[0] for h in hits if h[0] >= 0 and self.world.object_index(h[0]) is not None]
        if not bodies:
            return SealProbe(None, 0.0)
        body = max(set(bodies), key=bodies.count)
        points = np.array([h[3] for h in hits if h[0] == body])
        tilt_deg, off_plane_m = lip_plane(points, axis) if len(points) >= 3 else (0.0, 0.0)
        return SealProbe(body, lip_contact_fraction(
            points, axis, RAY_COUNT, self.tool.seal_max_tilt_deg, self.tool.compliance_m / 2),
            len(points), tilt_deg, off_plane_m)

    def update(self, now_s: float, dt_s: float) -> HoldEnd | None:
        """Advance one physics step; returns how a hold ended during it, if one did."""
        self._now_s = now_s
        if not self.suction_on:
            return None
        if self.held_body is None:
            probe = self.probe_seal()
            if probe.body_id is not None and probe.body_id != self._slipped_body and \
                    probe.rim_fraction >= self.tool.seal_rim_fraction:
                self._attach(probe.body_id, now_s)
                self._on_since_s = None  # sealed: no miss to say
            elif self._on_since_s is not None and (
                    self._best_probe is None or (probe.rim_fraction, probe.rays_on_body) >
                    (self._best_probe.rim_fraction, self._best_probe.rays_on_body)):
                self._best_probe = probe
                self._best_tool_xyz = tuple(
                    float(v) for v in self.world.tool_pose_world()[:3, 3])
            return None
        tool_pose = self.world.tool_pose_world()  # once a step, for both
        load = self._load_n(dt_s, tool_pose)
        if self._pressed_onto_support(tool_pose[:3, 2]):
            # The object's acceleration comes from what it is pressed onto as much as from
            # the cup, and a compressed bellows does not tear off. Counted as the cup's load,
            # 5 shoe boxes standing on their end in 1003 picks of the soak at b43a66a tore
            # off while the cup pressed on them, before their lift was sent.
            load = 0.0
        self.last_load_n = load
        self._peak_load_n = max(self._peak_load_n, load)
        if load > self.tool.max_holding_force_n:
            return self._drop(HoldEnd.OVERLOAD)
        if self._slip_at_s is not None and now_s >= self._slip_at_s:
            self._slipped_body = self.held_body
            return self._drop(HoldEnd.SLIP)
        return None

    def _attach(self, body: int, now_s: float) -> None:
        tool_pose = self.world.tool_pose_world()
        position, orientation = self.client.getBasePositionAndOrientation(body)
        tool_from_object = invert(tool_pose) @ matrix_from_xyz_quat(position, orientation)
        xyz, quat = xyz_quat_from_matrix(tool_from_object)
        self._held_centre_in_tool_m = tuple(float(v) for v in xyz)
        arm = self.world.arm
        self._constraint = self.client.createConstraint(
            arm.body_id, arm.tool_link_index, body, -1, pybullet.JOINT_FIXED, (0, 0, 0),
            xyz.tolist(), (0, 0, 0), quat.tolist(), (0, 0, 0, 1))
        self.client.changeConstraint(
            self._constraint, maxForce=HOLD_FORCE_FACTOR * self.tool.max_holding_force_n)
        self.held_body = body
        self._held_mass_kg = self.client.getDynamicsInfo(body, -1)[0]
        self._held_since_s = now_s
        self._peak_load_n = 0.0
        self._previous_velocity = None
        self._acceleration = np.zeros(3)
        self._slip_at_s = None
        if self.slip_probability > 0 and self.rng.random() < self.slip_probability:
            self._slip_at_s = now_s + float(self.rng.uniform(*SLIP_WINDOW_S))

    def _drop(self, why: HoldEnd) -> HoldEnd:
        arm = self.world.arm.body_id
        touching = sorted({self.world.body_label(contact[2]) for contact in
                           self.client.getContactPoints(bodyA=self.held_body)
                           if contact[2] != arm})
        tool_xyz = tuple(float(v) for v in self.world.tool_pose_world()[:3, 3])
        self.hold_log.append(HoldRecord(self.world.object_index(self.held_body),
                                        self._held_since_s, why, self._peak_load_n,
                                        self._held_centre_in_tool_m, self._now_s, tool_xyz,
                                        tuple(touching)))
        if self._constraint is not None:
            self.client.removeConstraint(self._constraint)
        self._constraint = None
        self.held_body = None
        self._slip_at_s = None
        self.last_hold_end = why
        return why

    def _pressed_onto_support(self, axis_world: np.ndarray) -> bool:
        """The cup presses the held object onto another body it touches (the press at the
        pick, a lowering onto the pile): the hold constraint pushes the object along the cup
        axis, away from the cup. pybullet reports the constraint's force on the cup, in world
        axes: along the axis when the object hangs from it, against it when pressed."""
        arm = self.world.arm.body_id
        if not any(contact[2] != arm for contact in self.client.getContactPoints(
                bodyA=self.held_body)):
            return False
        force = np.asarray(self.client.getConstraintState(self._constraint)[:3], dtype=float)
        return float(force @ axis_world) <= 0.0

    def _load_n(self, dt_s: float, tool_pose: np.ndarray) -> float:
        body = self.held_body
        mass = self._held_mass_kg
        velocity = np.array(self.client.getBaseVelocity(body)[0])
        if self._previous_velocity is not None:
            raw = (velocity - self._previous_velocity) / dt_s
            blend = min(dt_s / ACCELERATION_FILTER_S, 1.0)
            self._acceleration = (1 - blend) * self._acceleration + blend * raw
        self._previous_velocity = velocity
        force = mass * (self._acceleration - np.array([0.0, 0.0, -GRAVITY_M_S2]))
        axis = tool_pose[:3, 2]
        position, _ = self.client.getBasePositionAndOrientation(body)
        lever = np.array(position) - tool_pose[:3, 3]
        pull = float(-np.dot(force, axis))
        shear = np.linalg.norm(force + pull * axis)
        moment = np.cross(lever, force)
        peel = np.linalg.norm(moment - np.dot(moment, axis) * axis)
        return max(pull, 0.0) + shear / CUP_SHEAR_FRICTION + peel / self.tool.cup_radius_m
