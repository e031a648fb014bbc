"""The simulated cell behind the driver interface: physics, controller, suction, cameras.

No rclpy here: ``SimBridge`` is driven by one thread (the node's sim loop) and tested directly.
Commands from ROS callbacks reach it through the node's command queue, never concurrently.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

from cell_core.arm_controller import ArmController, ControllerState, joint_limits_for
from cell_core.description import CellDescription
from cell_core.errors import CellError
from cell_core.joint_trajectory import JointSpline
from cell_core.trajectory_command import TrajectoryCommand
from sim_bridge_node.config import SimBridgeConfig
from sim_bridge_node.depth_noise import apply_depth_noise, to_millimetres_u16
from sim_bridge_node.ground_truth import classify_object
from sim_bridge_node.render_worker import Renderer, RenderWorker, Snapshot
from sim_bridge_node.scene import SceneSpec, sample_scene
from sim_bridge_node.suction import HoldEnd, SuctionGripper
from sim_bridge_node.world import SimWorld
from sim_bridge_node.world_state import WorldState, WorldStateError


class RenderTimeout(CellError):
    pass


@dataclass(frozen=True)
class CameraFrame:
    """A frame ready to publish: as the driver would send it."""

    camera_name: str
    stamp_s: float
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_mm: np.ndarray  # (H, W) uint16, 0 = invalid
    instance_mask: np.ndarray  # (H, W) uint16, ground truth: object_id + 1, 0 = none


class SimBridge:
    def __init__(self, cell: CellDescription, config: SimBridgeConfig,
                 render_in_process: bool = False):
        self.cell = cell
        self.config = config
        self.limits = joint_limits_for(cell)
        self.time_step_s = 1.0 / config.physics_rate_hz
        self.time_s = 0.0
        self.client = BulletClient(pybullet.DIRECT)
        self._render_in_process = render_in_process
        self._worker: RenderWorker | None = None
        self._renderer: Renderer | None = None
        self.seed = config.seed
        self.hold_ends: list[tuple[float, HoldEnd]] = []
        self._build(config.seed)

    # --- scene -----------------------------------------------------------------------------
    def _build(self, seed: int) -> None:
        count = self.config.object_count
        if count < 0:
            count = sum(self.cell.default_mix.values())
        self.scene: SceneSpec = sample_scene(self.cell, seed, count, self.config.randomize_bins)
        self.world = SimWorld(self.client, self.cell, self.scene, time_step_s=self.time_step_s)
        self.controller = ArmController(self.limits, np.array(self.cell.arm.home_positions_rad),
                                        self.config.start_tolerance_rad)
        self.suction = SuctionGripper(self.world, self.cell.arm.end_effector,
                                      np.random.default_rng([seed, 1]),
                                      self.config.slip_probability)
        self._noise_rng = np.random.default_rng([seed, 2])
        self.seed = seed
        if self.config.cameras_enabled:
            if self._render_in_process:
                self._renderer = Renderer(self.cell, self.scene)
            elif self._worker is None:
                self._worker = RenderWorker(self.cell, self.scene)
            else:
                self._worker.set_scene(self.scene)

    def reset(self, seed: int | None = None) -> int:
        """A new scene (``seed``, or the next one) in the same process; sim time goes on."""
        self._build(self.seed + 1 if seed is None else seed)
        self.hold_ends.clear()
        return self.seed

    # --- kept across a restart (world_state.py) -------------------------------------------
    def capture_state(self) -> WorldState:
        positions, _ = self.world.joint_state()
        return WorldState(
            seed=self.seed, models=tuple(d.model_name for d in self.scene.drops),
            time_s=self.time_s, joint_positions_rad=tuple(float(q) for q in positions),
            object_poses=tuple((tuple(float(v) for v in p), tuple(float(v) for v in q))
                               for p, q in self.world.object_poses_world()))

    def restore_state(self, state: WorldState, time_s: float) -> None:
        """The world as ``state`` saved it (of this scene: its seed and models), at rest, the
        arm holding there with no trajectory, the suction off; sim time ``time_s``."""
        models = tuple(d.model_name for d in self.scene.drops)
        if not state.matches(self.seed, models):
            raise WorldStateError(
                f"the saved world is of seed {state.seed} with {len(state.models)} objects; "
                f"this scene is seed {self.seed} with {len(models)}")
        for body, (position, orientation) in zip(self.world.object_ids, state.object_poses,
                                                 strict=True):
            self.client.resetBasePositionAndOrientation(body, position, orientation)
            self.client.resetBaseVelocity(body, (0, 0, 0), (0, 0, 0))
        positions = np.array(state.joint_positions_rad)
        self.world.reset_joints(positions)
        self.controller.hold_at(positions)
        self.suction.set_suction(False)
        self.time_s = time_s

    # --- driver interface ------------------------------------------------------------------
    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.world.joint_state()

    def submit_trajectory(self, command: TrajectoryCommand) -> JointSpline:
        positions, _ = self.world.joint_state()
        return self.controller.submit(command, positions, self.time_s)

    def set_estop(self, pressed: bool) -> None:
        self.controller.set_estop(pressed, self.time_s)

    def set_suction(self, on: bool) -> None:
        self.suction.set_suction(on)

    @property
    def vacuum(self) -> bool:
        return self.suction.vacuum

    @property
    def controller_state(self) -> ControllerState:
        return self.controller.state(self.time_s)

    def step(self) -> None:
        positions, velocities = self.controller.setpoint(self.time_s + self.time_step_s)
        self.world.command_joints(positions, velocities)
        self.world.step()
        self.time_s += self.time_step_s
        ended = self.suction.update(self.time_s, self.time_step_s)
        if ended is not None:
            self.hold_ends.append((self.time_s, ended))

    # --- cameras ---------------------------------------------------------------------------
    def _snapshot(self, camera_names) -> Snapshot:
        positions, _ = self.world.joint_state()
        return Snapshot(self.time_s, positions, self.world.object_poses_world(),
                        tuple(camera_names))

    @property
    def renderer_busy(self) -> bool:
        return self._worker is not None and self._worker.busy

    def request_frames(self, camera_names) -> list[CameraFrame]:
        """Start rendering ``camera_names`` at the current state. With the worker the frames
        come later from ``poll_frames``; rendering in-process returns them now."""
        snapshot = self._snapshot(camera_names)
        if self._renderer is not None:
            return self._finish(self._renderer.render(snapshot))
        self._worker.request(snapshot)
        return []

    def poll_frames(self) -> list[CameraFrame]:
        if self._worker is None:
            return []
        rendered = self._worker.poll()
        return self._finish(rendered) if rendered else []

    def wait_frames(self, timeout_s: float) -> list[CameraFrame]:
        """Block until the frames in flight are rendered (lockstep when running as fast as
        possible). Raises ``RenderTimeout`` if the worker does not answer in ``timeout_s``."""
        if self._worker is None or not self._worker.busy:
            return []
        rendered = self._worker.wait(timeout_s)
        if rendered is None:
            raise RenderTimeout(f"render worker gave no frames within {timeout_s} s "
                                f"(alive: {self._worker.alive()})")
        return self._finish(rendered)

    def _finish(self, rendered) -> list[CameraFrame]:
        frames = []
        for frame in rendered:
            camera = self.cell.cameras[frame.camera_name]
            depth = frame.depth_m
            if self.config.depth_noise and camera.depth_noise.enabled:
                depth = apply_depth_noise(depth, camera.depth_noise, self._noise_rng)
            frames.append(CameraFrame(
                frame.camera_name, frame.stamp_s, frame.rgb,
                to_millimetres_u16(depth, camera.depth_min_m, camera.depth_max_m),
                frame.instance_mask))
        return frames

    # --- ground truth (evaluation only) ----------------------------------------------------
    def object_poses(self) -> list[tuple[np.ndarray, np.ndarray]]:
        return self.world.object_poses_world()

    def object_locations(self) -> list[str]:
        held = self.suction.held_body
        return [classify_object(position, self.scene.bins, body == held)
                for body, (position, _) in zip(self.world.object_ids, self.object_poses(),
                                               strict=True)]

    def object_motion(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Ground truth: object ``index``'s position [m] and linear velocity [m/s] in world."""
        body = self.world.object_ids[index]
        position, _ = self.client.getBasePositionAndOrientation(body)
        velocity, _ = self.client.getBaseVelocity(body)
        return np.array(position), np.array(velocity)

    def close(self) -> None:
        if self._worker is not None:
            self._worker.close()
            self._worker = None
        try:
            self.client.disconnect()
        except pybullet.error:
            pass
