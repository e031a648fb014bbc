"""The PyBullet world of one scene: table, bins, the arm with its tool, and the objects.

The physics client is passed in (``BulletClient``), never global, so the simulator, the render
worker and tests can each hold their own. ``build_world`` creates the bodies of a ``SceneSpec``;
``SimWorld`` reads and commands them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet

from cell_core.description import ArmDescription, BinPose, CellDescription
from cell_core.poses import matrix_from_xyz_quat
from cell_core.robot_model import tool_link_names, write_arm_with_tool_urdf
from sim_bridge_node.ground_truth import LOST, classify_object
from sim_bridge_node.scene import SceneSpec

GRAVITY_M_S2 = 9.81
BIN_RGBA = (0.35, 0.45, 0.55, 1.0)
TABLE_RGBA = (0.78, 0.74, 0.68, 1.0)


@dataclass
class ArmBodies:
    body_id: int
    joint_indices: list  # pybullet joint index per described joint
    tool_link_index: int


def _link_index_by_name(client, body_id: int) -> dict:
    names = {}
    for index in range(client.getNumJoints(body_id)):
        info = client.getJointInfo(body_id, index)
        names[info[12].decode()] = index
        names.setdefault("joint:" + info[1].decode(), index)
    return names


def bin_box_shapes(bin_pose: BinPose, wall_thickness_m: float, floor_thickness_m: float):
    """Floor and four walls of a bin as (half_extents, centre_in_bin) pairs (bin frame)."""
    length, width, height = bin_pose.inner_size_m
    t, f = wall_thickness_m, floor_thickness_m
    return [
        ((length / 2 + t, width / 2 + t, f / 2), (0.0, 0.0, f / 2)),
        ((t / 2, width / 2 + t, height / 2), (length / 2 + t / 2, 0.0, f + height / 2)),
        ((t / 2, width / 2 + t, height / 2), (-length / 2 - t / 2, 0.0, f + height / 2)),
        ((length / 2, t / 2, height / 2), (0.0, width / 2 + t / 2, f + height / 2)),
        ((length / 2, t / 2, height / 2), (0.0, -width / 2 - t / 2, f + height / 2)),
    ]


def create_bin(client, bin_pose: BinPose, wall_thickness_m: float, floor_thickness_m: float,
               with_collision: bool = True) -> int:
    boxes = bin_box_shapes(bin_pose, wall_thickness_m, floor_thickness_m)
    half_extents = [b[0] for b in boxes]
    centres = [b[1] for b in boxes]
    collision = -1
    if with_collision:
        collision = client.createCollisionShapeArray(
            [pybullet.GEOM_BOX] * len(boxes), halfExtents=half_extents,
            collisionFramePositions=centres)
    visual = client.createVisualShapeArray(
        [pybullet.GEOM_BOX] * len(boxes), halfExtents=half_extents,
        visualFramePositions=centres, rgbaColors=[BIN_RGBA] * len(boxes))
    position = (*bin_pose.center_xy_m, 0.0)
    orientation = pybullet.getQuaternionFromEuler((0.0, 0.0, bin_pose.yaw_rad))
    return client.createMultiBody(0.0, collision, visual, position, orientation)


def create_object(client, model, position, orientation_xyzw, with_collision: bool = True) -> int:
    if model.shape == "box":
        half = [s / 2 for s in model.size_m]
        collision = client.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
        visual = client.createVisualShape(pybullet.GEOM_BOX, halfExtents=half,
                                          rgbaColor=(*model.color_rgb, 1.0))
    else:
        collision = client.createCollisionShape(pybullet.GEOM_CYLINDER, radius=model.radius_m,
                                                height=model.size_m[2])
        visual = client.createVisualShape(pybullet.GEOM_CYLINDER, radius=model.radius_m,
                                          length=model.size_m[2],
                                          rgbaColor=(*model.color_rgb, 1.0))
    if not with_collision:
        collision = -1
    body = client.createMultiBody(model.mass_kg if with_collision else 0.0, collision, visual,
                                  position, orientation_xyzw)
    if with_collision:
        client.changeDynamics(body, -1, lateralFriction=0.7, spinningFriction=0.002,
                              rollingFriction=0.0005, restitution=0.05)
    return body


def load_arm(client, arm: ArmDescription) -> ArmBodies:
    urdf_path = write_arm_with_tool_urdf(arm)
    base = arm.base_pose.matrix
    orientation = pybullet.getQuaternionFromEuler(arm.base_pose.rotation_rpy_rad)
    body = client.loadURDF(urdf_path, base[:3, 3].tolist(), orientation, useFixedBase=True,
                           flags=pybullet.URDF_USE_INERTIA_FROM_FILE)
    index = _link_index_by_name(client, body)
    joint_indices = [index["joint:" + name] for name in arm.joint_names]
    for j, q in zip(joint_indices, arm.home_positions_rad, strict=True):
        client.resetJointState(body, j, q)
    return ArmBodies(body, joint_indices, index[tool_link_names(arm)["tool"]])


class SimWorld:
    """Bodies of one scene and the queries the bridge needs. ``visual_only`` builds a world
    without collision or dynamics, for the render worker that only poses bodies and draws."""

    def __init__(self, client, cell: CellDescription, scene: SceneSpec,
                 visual_only: bool = False, settle_s: float = 3.0, time_step_s: float = 1 / 240):
        self.client = client
        self.cell = cell
        self.scene = scene
        self.time_step_s = time_step_s
        client.resetSimulation()
        client.setGravity(0.0, 0.0, -GRAVITY_M_S2)
        client.setTimeStep(time_step_s)
        client.setPhysicsEngineParameter(numSolverIterations=30)
        table = cell.table
        half = (table.size_m[0] / 2, table.size_m[1] / 2, table.size_m[2] / 2)
        self.table_id = client.createMultiBody(
            0.0,
            client.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half),
            client.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=TABLE_RGBA),
            (*table.center_xy_m, -half[2]))
        self.bin_ids = {
            name: create_bin(client, scene.bins[name], d.wall_thickness_m, d.floor_thickness_m,
                             with_collision=not visual_only)
            for name, d in cell.bins.items()
        }
        self.arm = load_arm(client, cell.arm)
        self.object_ids: list[int] = []
        for drop in scene.drops:
            model = cell.objects[drop.model_name]
            position = list(drop.position_world_m)
            if not visual_only:
                # Spawn above whatever the pile already holds, so nothing starts interpenetrating.
                pile_top_m = max((client.getAABB(b)[1][2] for b in self.object_ids), default=0.0)
                position[2] = max(position[2], pile_top_m + model.max_extent_m / 2 + 0.01)
            body = create_object(client, model, position, drop.orientation_world_xyzw,
                                 with_collision=not visual_only)
            self.object_ids.append(body)
            if not visual_only:
                self._step_for(0.3)  # one at a time, so they settle into clutter
        if not visual_only:
            self.settle(settle_s)
            self._return_lost_objects()

    def _return_lost_objects(self, rounds: int = 8) -> None:
        """Drop again, over the source bin's centre, every object that bounced or was pushed
        out while the pile settled (as an operator would put it back), so every scene starts
        with all objects in the source bin. Deterministic: no random draws."""
        source = self.scene.bins["source"]
        for attempt in range(rounds):
            lost = [b for b in self.object_ids if classify_object(
                np.array(self.client.getBasePositionAndOrientation(b)[0]), {"source": source},
                held=False) == LOST]
            if not lost:
                return
            for body in lost:
                others = [b for b in self.object_ids if b != body]
                pile_top_m = max((self.client.getAABB(b)[1][2] for b in others), default=0.0)
                low, high = self.client.getAABB(body)
                offset = 0.05 * np.array([np.cos(attempt * 2.4), np.sin(attempt * 2.4)])
                position = [*(np.array(source.center_xy_m) + offset),
                            pile_top_m + (high[2] - low[2]) / 2 + 0.01]
                orientation = self.client.getBasePositionAndOrientation(body)[1]
                self.client.resetBasePositionAndOrientation(body, position, orientation)
                self.client.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0))
                self._step_for(0.4)
            self.settle(2.0)

    def _step_for(self, duration_s: float) -> None:
        for _ in range(int(round(duration_s / self.time_step_s))):
            self.client.stepSimulation()

    def settle(self, max_duration_s: float, speed_threshold_m_s: float = 0.005) -> None:
        """Step until every object is nearly still, at most ``max_duration_s``."""
        for _ in range(int(max_duration_s / 0.1)):
            self._step_for(0.1)
            speeds = [np.linalg.norm(self.client.getBaseVelocity(b)[0]) for b in self.object_ids]
            if not speeds or max(speeds) < speed_threshold_m_s:
                return

    # --- arm -------------------------------------------------------------------------------
    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        states = self.client.getJointStates(self.arm.body_id, self.arm.joint_indices)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def reset_joints(self, positions_rad) -> None:
        for j, q in zip(self.arm.joint_indices, positions_rad, strict=True):
            self.client.resetJointState(self.arm.body_id, j, float(q))

    def command_joints(self, positions_rad, velocities_rad_s) -> None:
        """Joint position servo toward the setpoint, with velocity feed-forward."""
        count = len(self.arm.joint_indices)
        self.client.setJointMotorControlArray(
            self.arm.body_id, self.arm.joint_indices, pybullet.POSITION_CONTROL,
            targetPositions=[float(v) for v in positions_rad],
            targetVelocities=[float(v) for v in velocities_rad_s],
            positionGains=[0.6] * count, velocityGains=[1.0] * count, forces=[500.0] * count)

    def tool_pose_world(self) -> np.ndarray:
        state = self.client.getLinkState(self.arm.body_id, self.arm.tool_link_index,
                                         computeLinkVelocity=0, computeForwardKinematics=1)
        return matrix_from_xyz_quat(state[4], state[5])

    # --- objects ---------------------------------------------------------------------------
    def object_poses_world(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return [tuple(np.array(v) for v in self.client.getBasePositionAndOrientation(b))
                for b in self.object_ids]

    def object_index(self, body_id: int) -> int | None:
        try:
            return self.object_ids.index(body_id)
        except ValueError:
            return None

    def step(self) -> None:
        self.client.stepSimulation()
