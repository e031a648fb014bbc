"""The task's model of when the arm is in a camera's view of a bin, against the simulator's own
renderer: the model may call a view blocked that is not (it asks a little later), never clear
one that is not (perception would see the arm, or the held object, as one more object)."""

from __future__ import annotations

import numpy as np
import pybullet
import pytest

from cell_core.description import BinPose, load_cell_description
from cell_core.kinematics import ArmKinematics
from cell_core.robot_model import joint_position_limits
from planner_node.inverse_kinematics import solve_with_restarts
from sim_bridge_node.camera_model import depth_buffer_to_metres
from sim_bridge_node.render_worker import FAR_M, NEAR_M, Renderer
from sim_bridge_node.scene import sample_scene
from task_node.camera_view import (
    TOOL_MARGIN_M,
    BinView,
    arm_spheres,
    clear_from_s,
)


@pytest.fixture(scope="module")
def rig():
    cell = load_cell_description()
    scene = sample_scene(cell, 3, 0, randomize_bins=True)
    renderer = Renderer(cell, scene)
    views = {}
    for camera in cell.cameras.values():
        name, pose = camera.looks_at_bin, scene.bins[camera.looks_at_bin]
        floor = cell.bins[name].floor_thickness_m
        views[name] = BinView.of(camera, name, pose, floor, floor + pose.inner_size_m[2])
    yield cell, scene, renderer, views, ArmKinematics(cell.arm)
    renderer.client.disconnect()


def _pixels_over_bin(cell, renderer, view, q, body_id) -> int:
    """Pixels where ``body_id`` is what the camera sees, and the ray through them meets the
    bin's box (as perception keeps it) at or beyond that surface: the body is in front of what
    perception looks at there, or among it."""
    renderer.world.reset_joints(q)
    camera = cell.cameras[view.camera_name]
    view_matrix, projection = renderer._matrices[camera.name]
    _, _, _, depth_buffer, segmentation = renderer.client.getCameraImage(
        camera.width_px, camera.height_px, view_matrix, projection,
        renderer=pybullet.ER_TINY_RENDERER, shadow=0)
    shape = (camera.height_px, camera.width_px)
    depth = depth_buffer_to_metres(np.asarray(depth_buffer, np.float32).reshape(shape),
                                   NEAR_M, FAR_M)
    segmentation = np.asarray(segmentation).reshape(shape)
    bodies = np.where(segmentation >= 0, segmentation & ((1 << 24) - 1), -1)
    v, u = np.nonzero(bodies == body_id)
    if len(u) == 0:
        return 0
    rays = np.stack([(u - camera.cx_px) / camera.fx_px, (v - camera.cy_px) / camera.fy_px,
                     np.ones(len(u))], axis=1)  # optical z = 1: the depth is the ray's scale
    return _ray_hits(camera.extrinsics.matrix, rays, depth[v, u], view.box_corners_world)


def _ray_hits(camera_world, rays_optical, depth_m, corners_world) -> int:
    """How many rays meet the box (its 8 corners, in ``BinView.of``'s order) at or beyond
    their depth (slab test in the box's axes)."""
    origin = corners_world[0]
    axes = np.array([corners_world[2] - origin, corners_world[1] - origin,
                     corners_world[4] - origin])  # x, y, z edges from the first corner
    lengths = np.linalg.norm(axes, axis=1)
    frame = axes / lengths[:, None]  # rows: the box's unit axes in world
    start = frame @ (camera_world[:3, 3] - origin)
    directions = (rays_optical @ camera_world[:3, :3].T) @ frame.T
    with np.errstate(divide="ignore", invalid="ignore"):
        low, high = (0.0 - start) / directions, (lengths - start) / directions
    enter = np.nanmax(np.minimum(low, high), axis=1)
    leave = np.nanmin(np.maximum(low, high), axis=1)
    return int(np.sum((leave >= enter) & (leave >= depth_m - 1e-3)))


def _arm(cell, kinematics, q):
    effector = cell.arm.end_effector
    return arm_spheres(kinematics.chain_points_world(q), effector.flange_to_tool_m,
                       effector.extrusion_radius_m + TOOL_MARGIN_M)


def _over(kinematics, limits, pose: BinPose, height_m: float, seed) -> np.ndarray:
    """The tool pointing down ``height_m`` above the bin's floor centre."""
    tool = np.eye(4)
    tool[:3, :3] = np.diag([1.0, -1.0, -1.0])
    tool[:3, 3] = (*pose.center_xy_m, height_m)
    return solve_with_restarts(kinematics, tool, seed, limits[:, 0], limits[:, 1])


def test_the_arm_is_never_called_clear_of_a_view_it_is_rendered_in(rig):
    cell, scene, renderer, views, kinematics = rig
    limits = np.array(joint_position_limits(cell.arm))
    home = np.array(cell.arm.home_positions_rad)
    over = {name: _over(kinematics, limits, scene.bins[name], 0.45, home) for name in views}
    rng = np.random.default_rng(0)
    # Along joint-space moves between the bins (as transfers and returns go), and anywhere.
    samples = [home, *over.values()]
    samples += [over["source"] + f * (over["target"] - over["source"])
                for f in np.linspace(0.0, 1.0, 21)]
    samples += [home + f * (over[name] - home) for name in views for f in (0.25, 0.5, 0.75)]
    samples += [rng.uniform(limits[:, 0], limits[:, 1]) for _ in range(40)]
    arm_id = renderer.world.arm.body_id
    verdicts = {True: 0, False: 0}
    for q in samples:
        for name, view in views.items():
            in_view = view.spheres_in_view(*_arm(cell, kinematics, q))
            rendered = _pixels_over_bin(cell, renderer, view, q, arm_id)
            assert in_view or rendered == 0, (
                f"called clear of the {name} camera's view, but {rendered} px of the arm "
                f"over the bin at q = {np.round(q, 3).tolist()}")
            verdicts[in_view] += 1
    # Useful as well as safe: over one bin the arm blocks that view and leaves the other clear.
    assert views["source"].spheres_in_view(*_arm(cell, kinematics, over["source"]))
    assert not views["source"].spheres_in_view(*_arm(cell, kinematics, over["target"]))
    assert not views["source"].spheres_in_view(*_arm(cell, kinematics, home))
    assert verdicts[False] >= 20
    assert _pixels_over_bin(cell, renderer, views["source"], over["source"], arm_id) > 0


def test_a_held_box_is_seen_over_the_bin_until_it_has_left(rig):
    cell, scene, renderer, views, kinematics = rig
    limits = np.array(joint_position_limits(cell.arm))
    home = np.array(cell.arm.home_positions_rad)
    box_m = (0.26, 0.16, 0.26)  # a shoe box held by its end, with the margin
    client = renderer.client
    half = [box_m[0] / 2, box_m[1] / 2, box_m[2] / 2]
    body = client.createMultiBody(0.0, -1, client.createVisualShape(
        pybullet.GEOM_BOX, halfExtents=half))
    source, target = scene.bins["source"], scene.bins["target"]
    start = _over(kinematics, limits, source, 0.45, home)
    end = _over(kinematics, limits, target, 0.45, start)
    seen_at = []
    for fraction in np.linspace(0.0, 1.0, 26):
        q = start + fraction * (end - start)
        tool = kinematics.tool_pose_world(q)
        centre = tool[:3, :3] @ np.array([0.0, 0.0, box_m[2] / 2]) + tool[:3, 3]
        client.resetBasePositionAndOrientation(body, centre, _quaternion(tool[:3, :3]))
        in_view = views["source"].held_in_view(tool, box_m)
        rendered = _pixels_over_bin(cell, renderer, views["source"], q, body)
        assert in_view or rendered == 0, f"held box called clear at {fraction:.2f}: {rendered} px"
        seen_at.append((in_view, rendered))
    assert seen_at[0][0] and seen_at[0][1] > 0  # over the bin: rendered there, and called so
    assert not seen_at[-1][0]
    client.removeBody(body)


def _quaternion(rotation: np.ndarray):
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(rotation).as_quat().tolist()


def test_a_look_is_clear_from_the_first_sample_after_the_last_one_in_view():
    assert clear_from_s([0.0, 0.1, 0.2, 0.3], [True, True, False, False]) == 0.2
    assert clear_from_s([0.0, 0.1, 0.2, 0.3], [False, True, False, False]) == 0.2
    assert clear_from_s([0.0, 0.1, 0.2], [False, False, False]) == 0.0
    assert clear_from_s([0.0, 0.1, 0.2], [False, False, True]) is None


def test_a_bin_behind_the_camera_has_no_view():
    import dataclasses

    cell = load_cell_description()
    camera = cell.cameras["source_camera"]
    seen = BinView.of(camera, "source", cell.bins["source"].nominal, 0.01, 0.17)
    assert seen.spheres_in_view([seen.box_corners_world.mean(axis=0)], 0.0)  # the bin itself
    # The camera turned to look straight up: the bin below is behind it.
    upward = dataclasses.replace(camera, extrinsics=dataclasses.replace(
        camera.extrinsics, rotation_rpy_rad=(0.0, 0.0, 0.0)))
    with pytest.raises(ValueError, match="behind"):
        BinView.of(upward, "source", cell.bins["source"].nominal, 0.01, 0.17)


def test_the_arm_at_home_is_out_of_both_views_wherever_the_scene_puts_the_bins():
    """The cell description's home: both cameras can look before the arm first moves."""
    cell = load_cell_description()
    kinematics = ArmKinematics(cell.arm)
    spheres = _arm(cell, kinematics, np.array(cell.arm.home_positions_rad))
    for camera in cell.cameras.values():
        description = cell.bins[camera.looks_at_bin]
        nominal = description.nominal
        dx, dy = description.randomize_center_xy_m
        dw, dl, _ = description.randomize_inner_size_m
        for sx in (-1, 0, 1):
            for sy in (-1, 0, 1):
                for syaw in (-1, 0, 1):
                    pose = BinPose((nominal.center_xy_m[0] + sx * dx,
                                    nominal.center_xy_m[1] + sy * dy),
                                   nominal.yaw_rad + syaw * description.randomize_yaw_rad,
                                   (nominal.inner_size_m[0] + dw, nominal.inner_size_m[1] + dl,
                                    nominal.inner_size_m[2]))
                    floor = description.floor_thickness_m
                    view = BinView.of(camera, camera.looks_at_bin, pose, floor,
                                      floor + pose.inner_size_m[2])
                    assert not view.spheres_in_view(*spheres), (camera.name, pose)
