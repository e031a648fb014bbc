"""Grasp geometry for the task: tool poses around a pick and the box the held object fills.

Pure numpy. The suction cup is symmetric about its axis, so the task turns each pick about the
approach axis to the tool yaw the arm already has (least wrist motion); the object seen at the
pick becomes the held body the planner checks lifts with, as the box it fills in tool axes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from cell_core.poses import tilt_from_down_deg


@dataclass(frozen=True)
class SeenObject:
    """An object as perception published it (a marker): pose, size, shape."""

    name: str
    pose_world: np.ndarray  # (4, 4)
    size_m: np.ndarray  # (3,)
    cylinder: bool


def keep_yaw(pick_pose_world: np.ndarray, current_tool_world: np.ndarray) -> np.ndarray:
    """The pick pose turned about its z axis so its x axis is as close as possible to the
    current tool x axis."""
    z = pick_pose_world[:3, 2]
    x = current_tool_world[:3, 0] - z * float(current_tool_world[:3, 0] @ z)
    if np.linalg.norm(x) < 1e-6:
        return pick_pose_world.copy()
    x /= np.linalg.norm(x)
    pose = pick_pose_world.copy()
    pose[:3, 0], pose[:3, 1] = x, np.cross(z, x)
    return pose


def turned_about_z(pose_world: np.ndarray, angle_rad: float) -> np.ndarray:
    """The pose turned by ``angle_rad`` about its own z axis."""
    c, s_ = np.cos(angle_rad), np.sin(angle_rad)
    turned = pose_world.copy()
    turned[:3, :2] = pose_world[:3, :2] @ np.array([[c, -s_], [s_, c]])
    return turned


def toward_vertical(pose_world: np.ndarray, max_deg: float) -> np.ndarray:
    """The pose with its z axis turned toward straight down by up to ``max_deg`` (about the
    point it is at): a tilted face approached less tilted, within what the seal tolerates."""
    z = pose_world[:3, 2]
    down = np.array([0.0, 0.0, -1.0])
    tilt = float(np.arccos(np.clip(z @ down, -1.0, 1.0)))
    axis = np.cross(z, down)
    if tilt < 1e-6 or np.linalg.norm(axis) < 1e-9:
        return pose_world.copy()
    turn = Rotation.from_rotvec(axis / np.linalg.norm(axis) * min(tilt, np.radians(max_deg)))
    turned = pose_world.copy()
    turned[:3, :3] = turn.as_matrix() @ pose_world[:3, :3]
    return turned


def world_up_in_tool(tool_pose_world: np.ndarray) -> np.ndarray:
    """The world's up in the axes of ``tool_pose_world`` ((0, 0, -1) with the cup down)."""
    return np.asarray(tool_pose_world, dtype=float)[:3, :3].T @ np.array([0.0, 0.0, 1.0])


def inward_from_walls(point_world: np.ndarray, bin_pose, within_m: float) -> np.ndarray:
    """(3,) world: the sum of the inward normals of the walls of ``bin_pose`` (a ``BinPose``)
    that ``point_world`` lies inside of and within ``within_m`` of; zero where none is."""
    local = bin_pose.in_bin(point_world)
    clearances = bin_pose.wall_clearances_m(point_world)
    inward_local = np.zeros(3)
    for axis in (0, 1):
        if 0.0 < clearances[axis] < within_m:
            inward_local[axis] = -np.sign(local[axis])
    return bin_pose.matrix[:3, :3] @ inward_local


def tilted_from_walls(contact_world: np.ndarray, face_pose_world: np.ndarray, bin_pose,
                      within_m: float, tilt_deg: float, level_deg: float) -> np.ndarray:
    """The contact pose turned by ``tilt_deg`` about the lip centre so the tool leans away
    from each wall of ``bin_pose`` (a ``BinPose``) the lip centre is within ``within_m`` of:
    upright, the tool's 18 mm extrusion comes within the planner's 3 mm padding of a wall
    nearer the lip centre than 22 mm, and a soap bar on its side against a wall has its face
    centre 17.5 mm from it. The cup still seals:
    turned only where the face itself (``face_pose_world``, z into the face) is within
    ``level_deg`` of level, so tilt and face add to less than the seal's 15 deg."""
    if tilt_from_down_deg(face_pose_world) > level_deg:
        return contact_world.copy()
    inward = inward_from_walls(contact_world[:3, 3], bin_pose, within_m)
    if not inward.any():
        return contact_world.copy()
    lean_axis = np.cross([0.0, 0.0, 1.0], inward)  # turns up toward inward: the tool leans in
    turn = Rotation.from_rotvec(lean_axis / np.linalg.norm(lean_axis) * np.radians(tilt_deg))
    tilted = contact_world.copy()
    tilted[:3, :3] = turn.as_matrix() @ contact_world[:3, :3]
    return tilted


MIN_AWAY_SHARE = 0.3  # a lying cylinder's axis leads away from a wall at least this much [1]


def shifted_from_walls(pick_pose_world: np.ndarray, seen: SeenObject, bin_pose,
                       within_m: float, lip_radius_m: float, margin_m: float,
                       max_shift_m: float) -> tuple[np.ndarray, float]:
    """The pick moved along its face, away from each wall of ``bin_pose`` its point is within
    ``within_m`` of, as far as the lip stays ``margin_m`` inside the seen face (a box face's
    rectangle, a cylinder's end disc) and at most ``max_shift_m``: a cup or extrusion the
    planner found against a wall clears it by as much, where the face has room (a can
    leaning on the wall, sealed at its end's centre, had the cup 2.5 mm from the wall; its end
    has 13 mm to spare about the lip). On a cylinder's curved side the pick moves along its
    top line only (the axis), where that leads away from the wall. Returns the pose and how
    far it moved [m]; unmoved (0) where no wall is near or the face has no room that way."""
    pose = np.asarray(pick_pose_world, dtype=float)
    point, normal = pose[:3, 3], pose[:3, 2]
    inward = inward_from_walls(point, bin_pose, within_m)
    along_face = inward - normal * float(inward @ normal)
    if np.linalg.norm(along_face) < 1e-6:
        return pose.copy(), 0.0
    along_face /= np.linalg.norm(along_face)
    rotation = seen.pose_world[:3, :3]
    face_axis = int(np.argmax(np.abs(rotation.T @ normal)))
    in_object = rotation.T @ (point - seen.pose_world[:3, 3])
    if seen.cylinder and face_axis != 2:
        # On the curved side, along its top line (the cylinder's axis) only, where that
        # leads away from the wall at all.
        axis_world = rotation[:, 2]
        toward = float(along_face @ axis_world)
        if abs(toward) < MIN_AWAY_SHARE:
            return pose.copy(), 0.0
        room = seen.size_m[2] / 2 - lip_radius_m - margin_m - in_object[2] * np.sign(toward)
        shift_m = float(np.clip(room, 0.0, max_shift_m))
        moved = pose.copy()
        moved[:3, 3] = point + axis_world * np.sign(toward) * shift_m
        return moved, shift_m
    direction = rotation.T @ along_face
    plane = [axis for axis in range(3) if axis != face_axis]
    if seen.cylinder:
        # Largest s with |p + s d| <= room over the end disc (p, d in its plane).
        room = seen.size_m[0] / 2 - lip_radius_m - margin_m
        p, d = in_object[plane], direction[plane]
        a, b, c = float(d @ d), float(p @ d), float(p @ p) - room ** 2
        if room <= 0.0 or a < 1e-12 or c > 0.0:
            return pose.copy(), 0.0
        shift_m = (-b + np.sqrt(b * b - a * c)) / a
    else:
        shift_m = max_shift_m
        for axis in plane:
            room = seen.size_m[axis] / 2 - lip_radius_m - margin_m
            if room <= 0.0 or abs(in_object[axis]) > room:
                return pose.copy(), 0.0
            if abs(direction[axis]) > 1e-9:
                edge = room * np.sign(direction[axis])
                shift_m = min(shift_m, (edge - in_object[axis]) / direction[axis])
    shift_m = float(np.clip(shift_m, 0.0, max_shift_m))
    moved = pose.copy()
    moved[:3, 3] = point + along_face * shift_m
    return moved, shift_m


def along_tool_z(pose_world: np.ndarray, distance_m: float) -> np.ndarray:
    """The pose moved ``distance_m`` along its own z (negative: back out of the face)."""
    moved = pose_world.copy()
    moved[:3, 3] += pose_world[:3, 2] * distance_m
    return moved


def object_at(pick_pose_world: np.ndarray, objects: list[SeenObject]) -> SeenObject | None:
    """The object whose surface the pick point lies on (within 1 cm)."""
    best, best_distance = None, 0.01
    for candidate in objects:
        local = (pick_pose_world[:3, 3] - candidate.pose_world[:3, 3]) @ \
            candidate.pose_world[:3, :3]
        half = candidate.size_m / 2
        outside = np.maximum(np.abs(local) - half, 0.0)
        distance = float(np.linalg.norm(outside)) if outside.any() else \
            float(np.min(half - np.abs(local)))
        if distance <= best_distance:
            best, best_distance = candidate, distance
    return best


def _corners_in_tool(seen: SeenObject, tool_pose_world: np.ndarray) -> np.ndarray:
    """(8, 3) the seen object's box corners in tool axes, about the tool's origin [m]."""
    half = seen.size_m / 2
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    world = (corners * half) @ seen.pose_world[:3, :3].T + seen.pose_world[:3, 3]
    return (world - tool_pose_world[:3, 3]) @ tool_pose_world[:3, :3]


def held_box_in_tool(seen: SeenObject, tool_pose_world: np.ndarray,
                     margin_m: float = 0.01) -> tuple[float, float, float]:
    """Extents (x, y, z) of the box the held object fills in tool axes (its corners' bounding
    box, plus a margin; z measured from the lip down)."""
    local = _corners_in_tool(seen, tool_pose_world)
    x = 2 * float(np.max(np.abs(local[:, 0]))) + margin_m
    y = 2 * float(np.max(np.abs(local[:, 1]))) + margin_m
    z = float(np.max(local[:, 2])) + margin_m
    return x, y, max(z, margin_m)


def footprint_in_tool(seen: SeenObject, tool_pose_world: np.ndarray,
                      margin_m: float = 0.01) -> tuple[float, float, float]:
    """The held object's outline seen along the cup's axis: (length, width, yaw) with the length
    along the direction ``yaw`` [rad] from the tool's x about the tool's z (the object's own
    horizontal axis; twice its corners' farthest reach along it and across it from the cup's
    axis, plus a margin). For a box held flat this is its face; ``held_box_in_tool``'s box in
    tool axes is larger for any box held askew (a 25 x 15 cm shoe box: 30 x 26 cm)."""
    rotation_in_tool = tool_pose_world[:3, :3].T @ seen.pose_world[:3, :3]
    vertical = int(np.argmax(np.abs(rotation_in_tool[2, :])))  # nearest the cup's axis
    horizontal = [a for a in range(3) if a != vertical]
    first = max(horizontal, key=lambda a: float(np.hypot(*rotation_in_tool[:2, a])))
    yaw = float(np.arctan2(rotation_in_tool[1, first], rotation_in_tool[0, first]))
    local = _corners_in_tool(seen, tool_pose_world)
    c, s_ = np.cos(yaw), np.sin(yaw)
    along = local[:, 0] * c + local[:, 1] * s_
    across = -local[:, 0] * s_ + local[:, 1] * c
    # About the cup's axis, as the placement sets it down (the cup a little off the centre).
    return (2 * float(np.max(np.abs(along))) + margin_m,
            2 * float(np.max(np.abs(across))) + margin_m, yaw)


GRAVITY_M_S2 = 9.81


def still_load_n(mass_kg: float, centre_in_tool_m: np.ndarray, up_in_tool: np.ndarray,
                 cup_radius_m: float, shear_friction: float) -> float:
    """The load an object held still puts on the cup: its weight ``m g`` along ``up_in_tool``
    (the world's up in tool axes, z from the lip into the object) taken by the cup as a pull
    along its axis, a shear across it (held up to ``shear_friction`` x the holding force) and
    a peel moment about the lip centre (held up to holding force x cup radius):
    ``max(pull, 0) + |shear| / friction + |peel| / radius``. Cup straight down, that is
    ``m g (1 + offset / r)``; tilted by t, the shear ``m g sin t`` and the moment of the weight
    about the lip, ``m g depth sin t``, add to it (a 0.6 kg shoe box held 5.5 cm deep with the
    cup tilted 33 deg: 23 N of the cup's 40, against 6 N cup down)."""
    up = np.asarray(up_in_tool, dtype=float)
    force = mass_kg * GRAVITY_M_S2 * up / np.linalg.norm(up)
    pull = -float(force[2])
    shear = float(np.hypot(force[0], force[1]))
    moment = np.cross(np.asarray(centre_in_tool_m, dtype=float), force)
    peel = float(np.hypot(moment[0], moment[1]))
    return max(pull, 0.0) + shear / shear_friction + peel / cup_radius_m


CUP_DOWN_UP_IN_TOOL = np.array([0.0, 0.0, -1.0])  # the world's up, in tool axes, cup down


def carry_speed(mass_kg: float, centre_in_tool_m: np.ndarray, holding_force_n: float,
                cup_radius_m: float, shear_friction: float,
                full_speed_acceleration_m_s2: float, slowest: float,
                up_in_tool: np.ndarray = CUP_DOWN_UP_IN_TOOL) -> float:
    """The share of the joint limits at which a held object stays on the cup (1: full speed).

    The cup carries m (a - g) at the object's centre ``centre_in_tool_m`` (tool axes, z from the
    lip down): the pull along its axis, a shear across it that the lip holds up to
    ``shear_friction`` x its holding force (the vacuum-gripper makers' rule of thumb, 0.5), and a
    peel moment about the lip that it holds up to holding force x cup radius. Held still, that
    is ``still_load_n`` at the cup's attitude (``up_in_tool``, the world's up in tool axes;
    cup down by default): m g (1 + offset / r) cup down, the offset being the centre's
    distance from the cup's axis, and more tilted.
    Each m/s^2 of tool acceleration adds m (1 / friction + depth / r) across the axis, or
    m (1 + offset / r) along it. The tool's peak acceleration is taken to scale with the share
    of the limits, ``full_speed_acceleration_m_s2`` at full speed: the speed returned keeps the
    peak load at the holding force. A shoe box held at its face centre (0.6 kg, 5 cm deep on a
    15 mm cup) gets about half speed; a cube full speed; an object the cup cannot even hold still
    the slowest."""
    offset_m = float(np.hypot(centre_in_tool_m[0], centre_in_tool_m[1]))
    depth_m = max(float(centre_in_tool_m[2]), 0.0)
    still_n = still_load_n(mass_kg, centre_in_tool_m, up_in_tool, cup_radius_m,
                           shear_friction)
    per_acceleration_n = mass_kg * max(1.0 / shear_friction + depth_m / cup_radius_m,
                                       1.0 + offset_m / cup_radius_m)
    if still_n >= holding_force_n:
        return slowest
    if per_acceleration_n <= 0.0:
        return 1.0
    tolerated_m_s2 = (holding_force_n - still_n) / per_acceleration_n
    return float(np.clip(tolerated_m_s2 / full_speed_acceleration_m_s2, slowest, 1.0))


def centre_in_tool(seen: SeenObject, tool_pose_world: np.ndarray) -> np.ndarray:
    """The seen object's centre (its centre of mass, for a uniform one) in tool axes [m]."""
    return (seen.pose_world[:3, 3] - tool_pose_world[:3, 3]) @ tool_pose_world[:3, :3]


def top_z_m(seen: SeenObject) -> float:
    """World z of the seen object's highest corner [m]."""
    reach = 0.5 * np.abs(seen.pose_world[2, :3]) @ seen.size_m
    return float(seen.pose_world[2, 3] + reach)


def resting_footprint_m(seen: SeenObject) -> tuple[float, float]:
    """The seen object's extents across its axis nearest the world's z, longest first: its
    outline seen from above as it lies, and as it will lie set down by the face it is
    picked from [m]."""
    up = int(np.argmax(np.abs(seen.pose_world[2, :3])))
    across = sorted((float(v) for i, v in enumerate(seen.size_m) if i != up), reverse=True)
    return across[0], across[1]


def largest_footprint_m(objects: list[SeenObject],
                        margin_m: float = 0.02) -> tuple[float, float] | None:
    """The largest (by area) of ``resting_footprint_m`` over ``objects``, grown by ``margin_m``
    (held, its outline about the cup is ``footprint_in_tool``'s: a margin larger, more where the
    cup is off its centre); None for none."""
    footprints = [resting_footprint_m(seen) for seen in objects]
    if not footprints:
        return None
    length, width = max(footprints, key=lambda f: f[0] * f[1])
    return length + margin_m, width + margin_m


def moved_m(seen: SeenObject, later: list[SeenObject]) -> float:
    """How far the centre of ``seen`` lies from the nearest object of its name in a later look
    ``later`` [m]; inf where that look has none of its name (gone, or seen as something else).
    Centres only: a box's symmetric fits turn it by half a turn without moving it."""
    return min((float(np.linalg.norm(other.pose_world[:3, 3] - seen.pose_world[:3, 3]))
                for other in later if other.name == seen.name), default=float("inf"))


def top_z_over_m(seen: SeenObject, xy_world, grown_m: float = 0.0) -> float | None:
    """World z where the vertical line through ``xy_world`` leaves the seen object's box (its
    top there, the box grown by ``grown_m`` each way); None where the line misses it."""
    rotation, centre = seen.pose_world[:3, :3], seen.pose_world[:3, 3]
    half = seen.size_m / 2 + grown_m
    start = rotation.T @ (np.array([xy_world[0], xy_world[1], centre[2]]) - centre)
    direction = rotation.T @ np.array([0.0, 0.0, 1.0])
    low, high = -np.inf, np.inf
    for axis in range(3):
        if abs(direction[axis]) < 1e-9:
            if abs(start[axis]) > half[axis]:
                return None
            continue
        a = (-half[axis] - start[axis]) / direction[axis]
        b = (half[axis] - start[axis]) / direction[axis]
        low, high = max(low, min(a, b)), min(high, max(a, b))
    if low > high:
        return None
    return float(centre[2] + high)


def resting_on(seen: SeenObject, objects: list[SeenObject], grown_m: float,
               gap_m: float) -> list[SeenObject]:
    """The other seen objects lying on ``seen``: each whose centre is over the seen box (grown
    by ``grown_m``; a box leaning on it has its centre a little past its edge) and above its
    top there by no more than its own half extent plus ``gap_m``. Lifted, ``seen`` takes
    them up with it or pulls their support away: in the 1000-pick soak at a171097, 10 of the
    14 times an object left the bins it was during the lift of a shoe box, a cereal box or a
    jar, and on the first looks of four of those scenes the lost object lay on the lifted one
    by this test."""
    on = []
    for other in objects:
        if other is seen:
            continue
        centre = other.pose_world[:3, 3]
        top_z = top_z_over_m(seen, centre[:2], grown_m)
        if top_z is None or centre[2] <= top_z:
            continue
        lowest_z_m = 2 * centre[2] - top_z_m(other)  # its lowest corner
        if lowest_z_m <= top_z + gap_m:
            on.append(other)
    return on
