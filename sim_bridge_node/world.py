"""The PyBullet world of one scene: table, bins, the arm with its tool, and the objects.

The physics client is passed in (``BulletClient``), never global, so the simulator, the render
worker and tests can each hold their own. ``SimWorld`` builds the bodies of a ``SceneSpec``
(with the builders in cell_core.cell_bodies) and reads and commands them.
"""

from __future__ import annotations

import numpy as np
import pybullet

from cell_core.cell_bodies import create_bin, create_object, create_table, load_arm
from cell_core.description import CellDescription
from cell_core.poses import matrix_from_xyz_quat
from sim_bridge_node.ground_truth import LOST, classify_object
from sim_bridge_node.scene import SceneSpec

GRAVITY_M_S2 = 9.81
SETTLE_STEP_S = 0.1  # the settling's check period [s]
SETTLED_SPEED_M_S = 0.005  # an object slower than this ...
SETTLED_TURN_RAD_S = 0.02  # ... and turning slower than this is still ...
SETTLED_FOR_S = 1.0  # ... and the pile settled once all are, this long in a row [s]


class SimWorld:
    """Bodies of one scene and the queries the bridge needs. ``visual_only`` builds a world
    without collision or dynamics, for the render worker that only poses bodies and draws."""

    def __init__(self, client, cell: CellDescription, scene: SceneSpec,
                 visual_only: bool = False, settle_s: float = 6.0, time_step_s: float = 1 / 240):
        self.client = client
        self.cell = cell
        self.scene = scene
        self.time_step_s = time_step_s
        client.resetSimulation()
        client.setGravity(0.0, 0.0, -GRAVITY_M_S2)
        client.setTimeStep(time_step_s)
        client.setPhysicsEngineParameter(numSolverIterations=30)
        self.table_id = create_table(client, cell.table)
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
            self.settle(4.0)

    def _step_for(self, duration_s: float) -> None:
        for _ in range(int(round(duration_s / self.time_step_s))):
            self.client.stepSimulation()

    def settle(self, max_duration_s: float, speed_threshold_m_s: float = SETTLED_SPEED_M_S,
               turn_threshold_rad_s: float = SETTLED_TURN_RAD_S,
               still_for_s: float = SETTLED_FOR_S) -> None:
        """Step until every object has been nearly still (moving and turning slower than the
        thresholds) for ``still_for_s`` in a row, at most ``max_duration_s``. A single still
        sample ended it before: a tea box balanced on a cube at the top of the pile passed
        it, tipped off 0.5 s later and fell 94 mm while the first look of the scene was
        taken (seed 1016 in every soak, its first pick finding nothing under the cup)."""
        still_s = 0.0
        for _ in range(int(round(max_duration_s / SETTLE_STEP_S))):
            self._step_for(SETTLE_STEP_S)
            velocities = [self.client.getBaseVelocity(b) for b in self.object_ids]
            still = all(np.linalg.norm(v) < speed_threshold_m_s and
                        np.linalg.norm(w) < turn_threshold_rad_s for v, w in velocities)
            still_s = still_s + SETTLE_STEP_S if still else 0.0
            if still_s >= still_for_s - 1e-9:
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

    def body_label(self, body_id: int) -> str:
        """What a body is, for logs: "object 3 (tea_box)", "source bin", "table", "arm"."""
        index = self.object_index(body_id)
        if index is not None:
            return f"object {index} ({self.scene.drops[index].model_name})"
        for name, bin_id in self.bin_ids.items():
            if bin_id == body_id:
                return f"{name} bin"
        if body_id == self.table_id:
            return "table"
        return "arm" if body_id == self.arm.body_id else f"body {body_id}"

    def step(self) -> None:
        self.client.stepSimulation()
