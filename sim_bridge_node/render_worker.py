"""Camera rendering in a worker process, so rendering never stalls physics.

pybullet holds the GIL while it renders, so a thread would stop the physics loop. The worker owns
its own DIRECT client with a visual-only copy of the scene. The bridge sends it a snapshot (sim
time, joint positions, object poses) and carries on stepping; the worker poses its bodies, renders
the cameras asked for and sends back color, ideal depth [m] and instance masks, stamped with the
snapshot's sim time. Noise is added on the bridge side, from its seeded generator.
"""

from __future__ import annotations

import multiprocessing
from dataclasses import dataclass

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

from cell_core.description import CellDescription
from sim_bridge_node.camera_model import depth_buffer_to_metres, projection_matrix, view_matrix
from sim_bridge_node.scene import SceneSpec
from sim_bridge_node.world import SimWorld

CLOSE_WAIT_S = 0.5
NEAR_M = 0.05
FAR_M = 5.0


@dataclass(frozen=True)
class Snapshot:
    stamp_s: float
    joint_positions: np.ndarray
    object_poses: list  # (position, quaternion xyzw) per object id
    camera_names: tuple[str, ...]


@dataclass(frozen=True)
class RenderedFrame:
    camera_name: str
    stamp_s: float
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray  # (H, W) float32, ideal
    instance_mask: np.ndarray  # (H, W) uint16: 0 background, object_id + 1 for objects


class Renderer:
    """Renders a scene from snapshots; used inside the worker process (and directly in tests)."""

    def __init__(self, cell: CellDescription, scene: SceneSpec):
        self.cell = cell
        self.client = BulletClient(pybullet.DIRECT)
        self.world = SimWorld(self.client, cell, scene, visual_only=True)
        self._matrices = {
            name: (view_matrix(camera), projection_matrix(camera, NEAR_M, FAR_M))
            for name, camera in cell.cameras.items()
        }
        # body id + 1 -> mask value (object_id + 1; 0 for everything else).
        self._mask_lut = np.zeros(self.client.getNumBodies() + 1, dtype=np.uint16)
        for index, body in enumerate(self.world.object_ids):
            self._mask_lut[body + 1] = index + 1

    def render(self, snapshot: Snapshot) -> list[RenderedFrame]:
        self.world.reset_joints(snapshot.joint_positions)
        for body, (position, orientation) in zip(self.world.object_ids, snapshot.object_poses,
                                                 strict=True):
            self.client.resetBasePositionAndOrientation(body, position, orientation)
        frames = []
        for name in snapshot.camera_names:
            camera = self.cell.cameras[name]
            view, projection = self._matrices[name]
            _, _, rgba, depth_buffer, segmentation = self.client.getCameraImage(
                camera.width_px, camera.height_px, view, projection,
                renderer=pybullet.ER_TINY_RENDERER, shadow=0)
            rgba = np.asarray(rgba, dtype=np.uint8).reshape(camera.height_px, camera.width_px, 4)
            depth = depth_buffer_to_metres(
                np.asarray(depth_buffer, dtype=np.float32).reshape(rgba.shape[:2]), NEAR_M, FAR_M)
            segmentation = np.asarray(segmentation, dtype=np.int64).reshape(rgba.shape[:2])
            body_ids = np.where(segmentation >= 0, segmentation & ((1 << 24) - 1), -1)
            mask = self._mask_lut[body_ids + 1]
            frames.append(RenderedFrame(name, snapshot.stamp_s, rgba[:, :, :3].copy(),
                                        depth.astype(np.float32), mask))
        return frames


def _worker_main(connection, cell: CellDescription, scene: SceneSpec) -> None:
    try:
        _serve(connection, cell, scene)
    except (KeyboardInterrupt, EOFError):
        return  # the node's Ctrl-C reaches its whole process group, or the node is gone


def _serve(connection, cell: CellDescription, scene: SceneSpec) -> None:
    renderer = Renderer(cell, scene)
    connection.send("ready")
    while True:
        message = connection.recv()
        if message is None:
            return
        if isinstance(message, SceneSpec):
            renderer = Renderer(cell, message)
            continue
        connection.send(renderer.render(message))


class RenderWorker:
    """Handle to the worker process: at most one snapshot in flight."""

    def __init__(self, cell: CellDescription, scene: SceneSpec, start_timeout_s: float = 30.0):
        context = multiprocessing.get_context("spawn")
        self._connection, child = context.Pipe()
        self._process = context.Process(target=_worker_main, args=(child, cell, scene),
                                        daemon=True, name="sim_render_worker")
        self._process.start()
        child.close()  # the worker's end: its death is then an end of file here
        try:
            ready = self._connection.poll(start_timeout_s) and self._connection.recv()
        except EOFError:  # it died starting (a Ctrl-C to the process group while it imports)
            ready = False
        if ready != "ready":
            code = self._process.exitcode
            self.close()
            raise RuntimeError(f"render worker did not start within {start_timeout_s} s"
                               + ("" if code is None else f" (it exited with status {code})"))
        self.busy = False

    def set_scene(self, scene: SceneSpec) -> None:
        if self.busy:  # drop the frame of the old scene
            self._connection.recv()
            self.busy = False
        self._connection.send(scene)

    def request(self, snapshot: Snapshot) -> None:
        self._connection.send(snapshot)
        self.busy = True

    def poll(self) -> list[RenderedFrame] | None:
        """Frames of the snapshot in flight, if they are ready now."""
        return self.wait(0.0)

    def wait(self, timeout_s: float) -> list[RenderedFrame] | None:
        """Frames of the snapshot in flight, waiting up to ``timeout_s`` for them."""
        if not self.busy or not self._connection.poll(timeout_s):
            return None
        self.busy = False
        return self._connection.recv()

    def alive(self) -> bool:
        return self._process.is_alive()

    def close(self) -> None:
        """Ask the worker to stop; kill it if it has not within CLOSE_WAIT_S (it holds nothing
        but its own DIRECT client and a pipe). A render takes tens of ms; a worker still
        importing pybullet, or starved on a loaded machine, took seconds, and the 2 s wait
        here put sim_bridge_node past the 5 s its Ctrl-C is allowed (start/stop cycle 26)."""
        try:
            self._connection.send(None)
        except (BrokenPipeError, OSError):
            pass
        self._process.join(timeout=CLOSE_WAIT_S)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(timeout=2.0)
