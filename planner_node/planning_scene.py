"""The planner's collision world: a PyBullet DIRECT client of its own, never the simulator's.

It holds the arm with its tool (the simulator's URDF), the table, both bins (from the cell
description or from the bin poses perception measured) and, optionally, a body attached to the
tool: the held object, or the worst-case envelope of the catalogue. A configuration is valid
when it is inside the joint limits and no checked pair of bodies is closer than ``padding_m``
(``SELF_PADDING_M`` between the arm's own links). Link 5 collides as convex pieces of its
mesh, not the mesh's one hull, which filled the hollow at joint 6 and made links 5 and 7 overlap
for |q6| > ~111 deg; with the pieces they stay 14 mm apart at joint 6's limit, as on the real
arm, where the joint limit is what keeps them apart (``models/kuka_iiwa14``).

Self-collision pairs follow MoveIt's allowed-collision-matrix practice (its setup assistant's
reasons): links adjacent in the kinematic tree, links touching at the home configuration
("default") and links that never come near each other over many random configurations ("never")
are not checked; the arm's base is mounted on the table, so that pair is not checked either.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import json
import os
from dataclasses import dataclass

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

from cell_core.cell_bodies import create_bin, create_table, link_index_by_name, load_arm
from cell_core.description import BinPose, CellDescription, ObjectModel
from cell_core.kinematics import ArmKinematics
from cell_core.poses import xyz_quat_from_matrix
from cell_core.robot_model import arm_with_tool_urdf, joint_position_limits, tool_link_names

BASE_LINK = -1
NEVER_SAMPLES = 3000  # random configurations for the "never in collision" test
NEVER_MARGIN_M = 0.03  # a pair this close in any sample stays checked
SELF_PADDING_M = 0.0005  # clearance kept between the arm's own links [m]
# A held body may stay this much deeper in what it touched at the start (a box perceived a few
# mm into the wall it leans on, lifted along it) [m]
TOUCH_TOLERANCE_M = 0.001
# ... if it was no deeper than this there: deeper, the held body's shape is wrong (a catalogue
# cylinder reaching through the floor), not the object's pose a few mm off [m]
TOUCH_MAX_DEPTH_M = 0.01
# Held bodies' collision shapes kept before the world is built again (each ~3.3 kB in the
# client; a rebuild takes ~18 ms; a pick makes a few new shapes)
MAX_HELD_SHAPES = 256
PARKED_XYZ_M = (0.0, 0.0, 5.0)  # where a held body is made, out of the way


@dataclass(frozen=True)
class AttachedBody:
    """A body hanging from the tool along its +z axis (the cup's approach direction): a
    cylinder symmetric about the axis, so any grasp yaw is covered, or, when the grasp is known
    (``box_m``), a box of those extents along the tool's x, y and z, centred on the tool's
    axis, turned ``yaw_rad`` about it (the held object's own outline, which for a box held
    askew is far smaller than its box in tool axes)."""

    name: str
    radius_m: float
    length_m: float
    box_m: tuple[float, float, float] | None = None
    yaw_rad: float = 0.0

    @classmethod
    def box(cls, name: str, x_m: float, y_m: float, z_m: float,
            yaw_rad: float = 0.0) -> AttachedBody:
        return cls(name, float(np.hypot(x_m, y_m)) / 2, z_m, (x_m, y_m, z_m), float(yaw_rad))

    @classmethod
    def envelope_of(cls, objects, grasp_offset_m: float = 0.02) -> AttachedBody:
        """Worst case over ``objects`` held by any face: radius the largest half face
        diagonal plus how far off the face centre a grasp may be, length the largest extent."""
        radius, length = 0.0, 0.0
        for model in objects:
            a, b, c = model.size_m
            if model.shape == "cylinder":
                faces = [(a, a), (a, c)]
            else:
                faces = [(a, b), (a, c), (b, c)]
            radius = max(radius, max(float(np.hypot(u, v)) / 2 for u, v in faces))
            length = max(length, model.max_extent_m)
        return cls("envelope", radius + grasp_offset_m, length)

    @classmethod
    def of_model(cls, model: ObjectModel, grasp_offset_m: float = 0.02) -> AttachedBody:
        body = cls.envelope_of([model], grasp_offset_m)
        return cls(model.name, body.radius_m, body.length_m)


@dataclass(frozen=True)
class Collision:
    body_a: str
    body_b: str
    distance_m: float  # negative: penetration

    def __str__(self) -> str:
        return f"{self.body_a} - {self.body_b} ({1000 * self.distance_m:.1f} mm)"


def sliding_on(collision: Collision, touches: dict[str, float],
               tolerance_m: float = TOUCH_TOLERANCE_M) -> bool:
    """A held body's contact with an obstacle it touched at the start (``touches``, from
    ``held_resting_on``) no deeper than there: it slides along what it rested on, a wall it leaned
    on, as MoveIt's touch links allow. Deeper than at the start is a collision."""
    return collision.body_a.startswith("held") and collision.body_b in touches and \
        collision.distance_m >= touches[collision.body_b] - tolerance_m


class PlanningScene:
    """Collision queries for one arm. Not thread-safe: one scene per planning thread."""

    def __init__(self, cell: CellDescription, bin_poses: dict[str, BinPose] | None = None,
                 padding_m: float = 0.01, cache_dir: str = ""):
        """``cache_dir``: where the arm's self-collision matrix is kept between starts (it
        takes a second or two to sample; "" computes it every time)."""
        self.cell = cell
        self.arm = cell.arm
        self.padding_m = padding_m
        self.kinematics = ArmKinematics(self.arm)
        self.client = BulletClient(connection_mode=pybullet.DIRECT)
        # The calls of every collision check, bound to this client once: BulletClient makes a
        # partial per call, a fifth of a check's time (the client's id stays through resets).
        client_id = self.client._client
        self._closest_points = functools.partial(pybullet.getClosestPoints,
                                                 physicsClientId=client_id)
        self._reset_joints = functools.partial(pybullet.resetJointStatesMultiDof,
                                               physicsClientId=client_id)
        self._reset_base = functools.partial(pybullet.resetBasePositionAndOrientation,
                                             physicsClientId=client_id)
        self.bin_poses = dict(bin_poses or {n: b.nominal for n, b in cell.bins.items()})
        self._build_world()
        limits = np.array(joint_position_limits(self.arm))
        self.lower_rad, self.upper_rad = limits[:, 0], limits[:, 1]
        self._link_names = {BASE_LINK: self.arm.base_link}
        for index in range(self.client.getNumJoints(self._arm_id)):
            self._link_names[index] = self.client.getJointInfo(self._arm_id, index)[12].decode()
        tool_links = tool_link_names(self.arm)
        by_name = link_index_by_name(self.client, self._arm_id)
        self._tool_links = {by_name[tool_links["extrusion"]], by_name[tool_links["cup"]],
                            by_name[tool_links["tool"]]}
        self.attached: AttachedBody | None = None
        self._attached_id: int | None = None
        self.world_builds = 1  # how often the world was built (rebuilt: ``attach``)
        self._self_pairs = self._cached_self_pairs(cache_dir)

    def _build_world(self) -> None:
        """The arm, the table and the bins, in an empty client; no held body yet."""
        bodies = load_arm(self.client, self.arm)
        self._arm_id = bodies.body_id
        self._joint_indices = bodies.joint_indices
        self._obstacles = {"table": create_table(self.client, self.cell.table)}
        for name, pose in self.bin_poses.items():
            description = self.cell.bins[name]
            self._obstacles[f"{name}_bin"] = create_bin(
                self.client, pose, description.wall_thickness_m, description.floor_thickness_m)
        # Held bodies' collision shapes by shape: PyBullet frees a collision shape only on
        # resetSimulation, never on removeBody (bullet3 #2086, #3319), so each is made once.
        self._held_shapes: dict[tuple, int] = {}

    def place_bins(self, bin_poses: dict[str, BinPose]) -> None:
        """Move the named bins to ``bin_poses`` (measured ones: a scene is built with the
        nominal bins while perception measures them, since its self-collision matrix takes a
        second). The world is rebuilt, so nothing may be attached."""
        unknown = set(bin_poses) - set(self.cell.bins)
        if unknown:
            raise ValueError(f"no bins named {sorted(unknown)} in the cell description (its "
                             f"bins: {sorted(self.cell.bins)})")
        if self.attached is not None:
            raise ValueError(f"bins moved with {self.attached.name!r} attached; detach first")
        if all(self.bin_poses[n] == p for n, p in bin_poses.items()):
            return
        self.bin_poses.update(bin_poses)
        self.client.resetSimulation()
        self._build_world()
        self.world_builds += 1

    def close(self) -> None:
        self.client.disconnect()

    # --- configuration -----------------------------------------------------------------------
    def within_limits(self, positions_rad: np.ndarray) -> bool:
        q = np.asarray(positions_rad)
        return bool(np.all(q >= self.lower_rad) and np.all(q <= self.upper_rad))

    def _set_positions(self, positions_rad) -> None:
        values = [[float(v)] for v in positions_rad]
        if len(values) != len(self._joint_indices):
            raise ValueError(f"{len(values)} joint positions for {len(self._joint_indices)} "
                             "joints")
        self._reset_joints(self._arm_id, self._joint_indices, values)
        if self._attached_id is not None:
            tool = self.kinematics.tool_pose_world(positions_rad)
            centre = tool.copy()
            centre[:3, 3] = tool[:3, 3] + tool[:3, 2] * self.attached.length_m / 2
            if self.attached.yaw_rad:
                c, s = np.cos(self.attached.yaw_rad), np.sin(self.attached.yaw_rad)
                centre[:3, :3] = tool[:3, :3] @ np.array([[c, -s, 0.0], [s, c, 0.0],
                                                          [0.0, 0.0, 1.0]])
            xyz, quat = xyz_quat_from_matrix(centre)
            self._reset_base(self._attached_id, xyz, quat)

    def attach(self, body: AttachedBody | None) -> None:
        """Hang ``body`` from the tool (None: nothing held). Cheap when it is unchanged. A
        collision shape is made once per shape since the world was last built, and the held
        body made from it each time (removed again when another is attached)."""
        if body == self.attached:
            return
        if self._attached_id is not None:
            self.client.removeBody(self._attached_id)
            self._attached_id = None
        self.attached = body
        if body is None:
            return
        key = ("box", body.box_m) if body.box_m is not None else (
            "cylinder", body.radius_m, body.length_m)
        if key not in self._held_shapes:
            if len(self._held_shapes) >= MAX_HELD_SHAPES:
                # Every new shape stays in the client until it is reset: without this the
                # planner kept 3.3 kB a shape, and grew 15 % over a 1000-pick soak.
                self.client.resetSimulation()
                self._build_world()
                self.world_builds += 1
            if body.box_m is not None:
                self._held_shapes[key] = self.client.createCollisionShape(
                    pybullet.GEOM_BOX, halfExtents=[v / 2 for v in body.box_m])
            else:
                self._held_shapes[key] = self.client.createCollisionShape(
                    pybullet.GEOM_CYLINDER, radius=body.radius_m, height=body.length_m)
        self._attached_id = self.client.createMultiBody(0.0, self._held_shapes[key], -1,
                                                        PARKED_XYZ_M)

    # --- queries ------------------------------------------------------------------------------
    def _cached_self_pairs(self, cache_dir: str) -> list[tuple[int, int]]:
        """``_checked_self_pairs``, from ``cache_dir`` when it holds them for this arm (its URDF
        with the tool, its home and limits, the sampling): like MoveIt's SRDF, computed once."""
        if not cache_dir:
            return self._checked_self_pairs()
        content = {"version": 1, "urdf_sha256": hashlib.sha256(
            arm_with_tool_urdf(self.arm).encode()).hexdigest(),
            "home": np.round(self.arm.home_positions_rad, 9).tolist(),
            "limits": [self.lower_rad.round(9).tolist(), self.upper_rad.round(9).tolist()],
            "samples": NEVER_SAMPLES, "margin_m": NEVER_MARGIN_M,
            "links": [self._link_names[i] for i in sorted(self._link_names)]}
        key = hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:20]
        path = os.path.join(cache_dir, f"self_collision_{key}.json")
        try:
            with open(path) as file:
                return [(int(a), int(b)) for a, b in json.load(file)["pairs"]]
        except (OSError, ValueError, KeyError, TypeError):
            pass  # not there yet, or unreadable: computed (again) and written
        pairs = self._checked_self_pairs()
        os.makedirs(cache_dir, exist_ok=True)
        partial = f"{path}.{os.getpid()}.tmp"
        with open(partial, "w") as file:
            json.dump({**content, "pairs": pairs}, file)
        os.replace(partial, path)  # atomic: a planner starting beside this one reads all or none
        return pairs

    def _checked_self_pairs(self) -> list[tuple[int, int]]:
        adjacent = set()
        for index in range(self.client.getNumJoints(self._arm_id)):
            parent = self.client.getJointInfo(self._arm_id, index)[16]
            adjacent.add(frozenset((index, parent)))
        # Tool links are one rigid body with link 7: never checked against each other.
        for a, b in itertools.combinations(self._tool_links | {self._flange_index()}, 2):
            adjacent.add(frozenset((a, b)))
        self._set_positions(self.arm.home_positions_rad)
        links = sorted(self._link_names)
        candidates = []
        for a, b in itertools.combinations(links, 2):
            if frozenset((a, b)) in adjacent:
                continue
            if self._closest_points(self._arm_id, self._arm_id, 0.0, a, b):
                continue  # touching at home: by design (the ACM's "default" collisions)
            candidates.append((a, b))
        rng = np.random.default_rng(0)  # deterministic: the same matrix on every start
        near = set()
        for _ in range(NEVER_SAMPLES):
            self._set_positions(rng.uniform(self.lower_rad, self.upper_rad))
            for pair in candidates:
                if pair not in near and self._closest_points(
                        self._arm_id, self._arm_id, NEVER_MARGIN_M, *pair):
                    near.add(pair)
        return [pair for pair in candidates if pair in near]

    def _flange_index(self) -> int:
        return link_index_by_name(self.client, self._arm_id)[self.arm.flange_link]

    def collisions(self, positions_rad, padding_m: float | None = None,
                   first_only: bool = False) -> list[Collision]:
        """Pairs closer than the padding at ``positions_rad`` (joint limits not checked)."""
        padding = self.padding_m if padding_m is None else padding_m
        self._set_positions(positions_rad)
        found: list[Collision] = []
        closest, arm = self._closest_points, self._arm_id
        for name, body in self._obstacles.items():
            for point in closest(arm, body, padding):
                if point[3] == BASE_LINK and name == "table":
                    continue  # the arm is mounted on the table
                found.append(Collision(self._link_names[point[3]], name, point[8]))
                if first_only:
                    return found
        if self._attached_id is not None:
            held = f"held {self.attached.name}"
            for name, body in self._obstacles.items():
                for point in closest(self._attached_id, body, padding):
                    found.append(Collision(held, name, point[8]))
                    if first_only:
                        return found
            for point in closest(self._attached_id, arm, padding):
                if point[4] not in self._tool_links:
                    found.append(Collision(held, self._link_names[point[4]], point[8]))
                    if first_only:
                        return found
        for a, b in self._self_pairs:  # the arm's own links: MoveIt pads these by nothing
            for point in closest(arm, arm, min(padding, SELF_PADDING_M), a, b):
                found.append(Collision(self._link_names[a], self._link_names[b], point[8]))
                if first_only:
                    return found
        return found

    def held_resting_on(self, positions_rad, padding_m: float | None = None) -> dict[str, float]:
        """The obstacles the held body is within the padding of at ``positions_rad``, each with
        the distance of its deepest point (negative: penetration), where that is shallow enough
        to be what the object rests or leans on (no deeper than TOUCH_MAX_DEPTH_M)."""
        touches: dict[str, float] = {}
        for c in self.collisions(positions_rad, padding_m):
            if c.body_a.startswith("held"):
                touches[c.body_b] = min(touches.get(c.body_b, np.inf), c.distance_m)
        return {name: depth for name, depth in touches.items() if depth >= -TOUCH_MAX_DEPTH_M}

    def is_valid(self, positions_rad, padding_m: float | None = None) -> bool:
        q = np.asarray(positions_rad, dtype=float)
        if not np.all(np.isfinite(q)) or not self.within_limits(q):
            return False
        return not self.collisions(q, padding_m, first_only=True)

    def first_invalid(self, path_rad: np.ndarray, max_step_rad: float,
                      padding_m: float | None = None) -> int | None:
        """Index of the first invalid configuration along the polyline ``path_rad`` (N, dof),
        checked at ``max_step_rad`` steps between points; None when the whole path is valid.
        The index refers to the segment ``path_rad[index - 1] -> path_rad[index]``."""
        path = np.asarray(path_rad, dtype=float)
        if not self.is_valid(path[0], padding_m):
            return 0
        for index in range(1, len(path)):
            step = path[index] - path[index - 1]
            count = max(1, int(np.ceil(np.max(np.abs(step)) / max_step_rad)))
            for fraction in np.arange(1, count + 1) / count:
                if not self.is_valid(path[index - 1] + fraction * step, padding_m):
                    return index
        return None
