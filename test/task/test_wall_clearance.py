"""The tool's clearance to the source bin (task_node/wall_clearance.py) against the planner's
own collision world: the same bin pose, the arm put there by the planner's IK."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cell_core.arm_controller import joint_limits_for
from cell_core.description import BinPose, load_cell_description
from cell_core.kinematics import ArmKinematics
from cell_core.robot_model import tool_collision_cylinders, tool_link_names
from planner_node.inverse_kinematics import IkFailure, solve_with_restarts
from planner_node.planning_scene import PlanningScene
from task_node.wall_clearance import ToolWallClearance

QUERY_M = 0.02  # the planner's pairs are asked for within this [m]


@pytest.fixture(scope="module")
def cell_and_scene():
    cell = load_cell_description()
    nominal = cell.bins["source"].nominal
    # a bin off its nominal pose, as perception measures one
    source = BinPose((nominal.center_xy_m[0] + 0.012, nominal.center_xy_m[1] - 0.009),
                     nominal.yaw_rad + np.radians(4.0), (0.452, 0.308, 0.16))
    bins = {"source": source, "target": cell.bins["target"].nominal}
    scene = PlanningScene(cell, bins, padding_m=QUERY_M)
    yield cell, scene, source
    scene.close()


def _clearance_of(cell):
    source = cell.bins["source"]
    return ToolWallClearance.of(tool_collision_cylinders(cell.arm.end_effector),
                                source.wall_thickness_m, source.floor_thickness_m)


def _near_wall_pose(rng, bin_pose: BinPose):
    """A tool pose with its lip 5-45 mm inside a wall (or a corner) of ``bin_pose``, 5-100
    mm below its rim, pointing down within 25 deg, at any yaw."""
    half = np.asarray(bin_pose.inner_size_m[:2]) / 2
    local = rng.uniform(-half + 0.005, half - 0.005)
    for axis in rng.permutation(2)[:rng.integers(1, 3)]:
        local[axis] = np.sign(rng.uniform(-1, 1)) * (half[axis] - rng.uniform(0.005, 0.045))
    rim_z = 0.01 + bin_pose.inner_size_m[2]
    point = bin_pose.matrix @ np.array([*local, rim_z - rng.uniform(0.005, 0.10), 1.0])
    tilt = Rotation.from_rotvec(np.radians(rng.uniform(0.0, 25.0))
                                * np.array([*rng.normal(size=2), 0.0]) / 1.0)
    down = Rotation.from_matrix(np.diag([1.0, -1.0, -1.0]))
    yaw = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi))
    pose = np.eye(4)
    pose[:3, :3] = (tilt * down * yaw).as_matrix()
    pose[:3, 3] = point[:3]
    return pose


def _planner_clearance_m(scene, q, tool_names) -> float:
    found = [c.distance_m for c in scene.collisions(q, QUERY_M)
             if c.body_a in tool_names and c.body_b == "source_bin"]
    return min(found, default=np.inf)


def test_the_clearance_is_the_planners_at_poses_by_the_walls(cell_and_scene):
    cell, scene, source = cell_and_scene
    clearance = _clearance_of(cell)
    kinematics = ArmKinematics(cell.arm)
    limits = joint_limits_for(cell)
    names = tool_link_names(cell.arm)
    tool_names = {names["extrusion"], names["cup"]}
    rng = np.random.default_rng(11)
    compared, near = 0, 0
    seed_q = np.array([-0.7, 0.5, 0.0, -1.3, 0.0, 1.3, 0.0])
    for _ in range(120):
        pose = _near_wall_pose(rng, source)
        try:
            q = solve_with_restarts(kinematics, pose, seed_q, limits.lower_rad,
                                    limits.upper_rad, restarts=4)
        except IkFailure:
            continue
        reached = kinematics.tool_pose_world(q)
        planner_m = _planner_clearance_m(scene, q, tool_names)
        ours_m = clearance.at_pose_m(reached, source)
        compared += 1
        if planner_m == np.inf:  # farther than the query: so must ours be (to within 0.5 mm)
            assert ours_m > QUERY_M - 0.0005, (pose, ours_m)
            continue
        if planner_m < 0.0:  # through a wall: ours too (its depth is no measure in a thin wall)
            assert ours_m < 0.0, (pose, ours_m, planner_m)
            continue
        near += 1
        assert ours_m == pytest.approx(planner_m, abs=0.0005), (pose, ours_m, planner_m)
    assert compared >= 80 and near >= 30  # the poses came near the walls, and were reached


def test_the_approach_clearance_is_the_least_along_it(cell_and_scene):
    cell, _, source = cell_and_scene
    clearance = _clearance_of(cell)
    # Straight down by the +y wall, the lip 25 mm inside it: the 18 mm extrusion is 7 mm from
    # the wall below the rim (6 mm with the planner's margin) and clear of it above.
    width_half = source.inner_size_m[1] / 2
    contact = np.eye(4)
    contact[:3, :3] = np.diag([1.0, -1.0, -1.0])
    contact[:3, 3] = (source.matrix @ np.array([0.0, width_half - 0.025, 0.09, 1.0]))[:3]
    contact[:3, :3] = source.matrix[:3, :3] @ contact[:3, :3]
    assert clearance.at_pose_m(contact, source) == pytest.approx(0.006, abs=3e-4)
    above = contact.copy()
    above[2, 3] += 0.25  # the lip 0.17 m above the rim, the extrusion above it too
    assert clearance.at_pose_m(above, source) > 0.02
    assert clearance.along_approach_m(above, contact, source) == pytest.approx(0.006, abs=3e-4)
    # Leaning 20 deg toward that wall, the extrusion's far end comes nearer it.
    lean = Rotation.from_rotvec(np.radians(20.0) * source.matrix[:3, 0]).as_matrix()
    leaning = contact.copy()
    leaning[:3, :3] = lean @ contact[:3, :3]
    toward = clearance.at_pose_m(leaning, source)
    leaning[:3, :3] = lean.T @ contact[:3, :3]
    assert min(toward, clearance.at_pose_m(leaning, source)) < 0.0  # one of them hits it


def test_a_tool_without_cylinders_is_refused():
    with pytest.raises(ValueError, match="no collision cylinders"):
        ToolWallClearance.of((), 0.01, 0.01)
    with pytest.raises(ValueError, match="not a cylinder"):
        ToolWallClearance.of(((0.01, 0.05, 0.02),), 0.01, 0.01)
