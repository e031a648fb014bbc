"""planner_node without ROS: kinematics, collisions, timing, Cartesian lines, requests, cache."""

from __future__ import annotations

import json

import numpy as np
import pybullet
import pytest
from pybullet_utils.bullet_client import BulletClient
from scipy.spatial.transform import Rotation

from cell_core.cell_bodies import link_index_by_name
from cell_core.description import BinPose
from cell_core.hermite import hermite_spline
from cell_core.kinematics import ArmKinematics
from cell_core.poses import matrix_from_xyz_rpy, transform_points
from cell_core.robot_model import write_arm_with_tool_urdf
from planner_node.cartesian import straight_line_path
from planner_node.inverse_kinematics import IkFailure, solve, solve_with_restarts
from planner_node.motion_library import LibrarySettings
from planner_node.ompl_adapter import DIRECT, PlanningStopped, plan_joint_path
from planner_node.planner import (
    CartesianRequest,
    JointRequest,
    MotionPlanner,
    PlannerSettings,
    PlanningFailed,
)
from planner_node.planning_scene import PlanningScene
from planner_node.requests import RequestError, RequestPairer, describe_request, parse_options
from planner_node.time_parameterization import densify, time_optimal

SMALL_LIBRARY = LibrarySettings(grid_points_per_bin=1, clearance_m=0.03, rrt_star_budget_s=0.5,
                                simplify_budget_s=0.2, resolution_rad=0.01, padding_m=0.01)


@pytest.fixture(scope="module")
def scene(cell):
    scene = PlanningScene(cell)
    yield scene
    scene.close()


@pytest.fixture(scope="module")
def planner(cell, tmp_path_factory):
    planner = MotionPlanner(cell, PlannerSettings(library=SMALL_LIBRARY))
    planner.prepare_library(str(tmp_path_factory.mktemp("cache")), log=lambda _: None)
    yield planner
    planner.close()


def down_pose(xyz, yaw_rad=0.0):
    return matrix_from_xyz_rpy(xyz, (np.pi, 0.0, yaw_rad))


def test_fk_agrees_with_pybullet(cell):
    arm = cell.arm
    kinematics = ArmKinematics(arm)
    client = BulletClient(connection_mode=pybullet.DIRECT)
    try:
        body = client.loadURDF(write_arm_with_tool_urdf(arm), useFixedBase=True)
        names = link_index_by_name(client, body)
        joints = [names["joint:" + n] for n in arm.joint_names]
        tool = names[arm.tool_frame]
        rng = np.random.default_rng(3)
        worst_m, worst_rad = 0.0, 0.0
        for _ in range(200):
            q = rng.uniform(-2.0, 2.0, arm.dof)
            for index, value in zip(joints, q, strict=True):
                client.resetJointState(body, index, value)
            state = client.getLinkState(body, tool, computeForwardKinematics=1)
            ours = kinematics.tool_pose_world(q)
            worst_m = max(worst_m, np.linalg.norm(ours[:3, 3] - np.array(state[4])))
            theirs = Rotation.from_quat(state[5]).as_matrix()
            worst_rad = max(worst_rad, Rotation.from_matrix(ours[:3, :3] @ theirs.T).magnitude())
    finally:
        client.disconnect()
    assert worst_m < 1e-6
    assert worst_rad < 1e-6


def test_jacobian_matches_finite_differences(cell):
    kinematics = ArmKinematics(cell.arm)
    q = np.array([0.3, 0.5, -0.2, -1.2, 0.4, 1.0, 0.1])
    jacobian, tool = kinematics.jacobian_world(q)
    for j in range(kinematics.dof):
        dq = np.zeros(kinematics.dof)
        dq[j] = 1e-7
        moved = kinematics.tool_pose_world(q + dq)
        linear = (moved[:3, 3] - tool[:3, 3]) / 1e-7
        angular = Rotation.from_matrix(moved[:3, :3] @ tool[:3, :3].T).as_rotvec() / 1e-7
        np.testing.assert_allclose(jacobian[:3, j], linear, atol=1e-5)
        np.testing.assert_allclose(jacobian[3:, j], angular, atol=1e-5)


def test_ik_round_trips(scene):
    rng = np.random.default_rng(5)
    home = np.array(scene.arm.home_positions_rad)
    solved = 0
    for _ in range(30):
        q_true = np.clip(home + rng.uniform(-0.6, 0.6, scene.arm.dof), scene.lower_rad,
                         scene.upper_rad)
        target = scene.kinematics.tool_pose_world(q_true)
        q = solve_with_restarts(scene.kinematics, target, home, scene.lower_rad,
                                scene.upper_rad)
        reached = scene.kinematics.tool_pose_world(q)
        assert np.linalg.norm(reached[:3, 3] - target[:3, 3]) < 2e-4
        assert Rotation.from_matrix(reached[:3, :3] @ target[:3, :3].T).magnitude() < 2e-3
        assert scene.within_limits(q)
        solved += 1
    assert solved == 30


def test_ik_holds_a_joint_at_its_limit_and_reaches_the_pose_with_the_others(scene):
    """Poses a few mm past where one joint meets its limit, from a seed just inside it: the
    7-joint arm reaches most of them with that joint held at its limit. Clipping the full
    step instead left the solver short by up to a few mm (59 of these 100 solved; now 79)."""
    from planner_node.cartesian import IK_STEP_SETTINGS

    rng = np.random.default_rng(0)
    home = np.array(scene.arm.home_positions_rad)
    lower, upper = scene.lower_rad, scene.upper_rad
    solved = 0
    for _ in range(100):
        q_limit = np.clip(home + rng.uniform(-1.2, 1.2, 7), lower, upper)
        joint = rng.integers(0, 7)
        q_limit[joint] = upper[joint] if rng.random() < 0.5 else lower[joint]
        seed = q_limit + rng.normal(0.0, 0.03, 7)
        seed[joint] = q_limit[joint] - np.sign(q_limit[joint]) * 0.02
        target = scene.kinematics.tool_pose_world(q_limit)
        target[:3, 3] += rng.normal(0.0, 0.003, 3)
        try:
            q = solve(scene.kinematics, target, np.clip(seed, lower, upper), lower, upper,
                      IK_STEP_SETTINGS)
        except IkFailure:
            continue
        solved += 1
        assert scene.within_limits(q)
        assert np.linalg.norm(scene.kinematics.tool_pose_world(q)[:3, 3] - target[:3, 3]) < 1e-5
    assert solved >= 70, solved


def test_via_reaches_the_first_waypoint_in_another_posture_where_its_line_cannot(planner, cell):
    """A face tilted 48 deg in the source bin: the straight line from above_source to just
    above it jumps 7.7 deg in a joint between two IK steps. ``via=above_source`` reaches it
    by a joint move in another posture of the arm instead, and goes straight down from there;
    the refusal had said why the line failed."""
    settings = planner.settings
    above_source = planner.library.configurations["above_source"]
    contact = np.eye(4)
    contact[:3, :3] = Rotation.from_rotvec([-2.38407, -0.58564, 0.82722]).as_matrix()
    contact[:3, 3] = (0.44015, -0.23126, 0.08018)
    pre = contact.copy()
    pre[:3, 3] -= 0.08 * contact[:3, 2]
    line = straight_line_path(planner.scene, above_source, [pre, contact],
                              settings.cartesian_step_m, settings.cartesian_step_rad,
                              settings.cartesian_max_joint_step_rad)
    assert line.fraction < 1.0 and "joint jump" in line.stop_reason, line.stop_reason
    approach = planner.plan_cartesian(CartesianRequest(
        cell.arm.joint_names, above_source, (pre, contact), via="above_source")).trajectory
    kinematics = planner.scene.kinematics
    np.testing.assert_allclose(approach.positions_rad[0], above_source, atol=1e-9)
    np.testing.assert_allclose(kinematics.tool_pose_world(approach.positions_rad[-1]), contact,
                               atol=2e-3)
    assert planner.scene.within_limits(approach.positions_rad[-1])


def test_ik_says_why_it_fails(scene):
    home = np.array(scene.arm.home_positions_rad)
    with pytest.raises(IkFailure, match="did not converge"):
        solve(scene.kinematics, down_pose((2.0, 0.0, 0.3)), home, scene.lower_rad,
              scene.upper_rad)
    with pytest.raises(IkFailure, match="not a finite"):
        solve(scene.kinematics, np.full((4, 4), np.nan), home, scene.lower_rad,
              scene.upper_rad)


def test_collision_checker_finds_a_known_collision_and_passes_a_free_pose(scene, cell):
    home = np.array(cell.arm.home_positions_rad)
    assert scene.collisions(home) == []
    assert scene.is_valid(home)
    # Tool pushed 3 cm into the source bin's floor.
    source = cell.bins["source"].nominal
    q = solve_with_restarts(scene.kinematics, down_pose((*source.center_xy_m, -0.02)), home,
                            scene.lower_rad, scene.upper_rad)
    hits = scene.collisions(q)
    assert any(c.body_b == "source_bin" for c in hits), hits
    assert not scene.is_valid(q)
    # Folded onto itself: the cup against link 1, clear of the table.
    folded = home.copy()
    folded[1], folded[3], folded[5] = 1.0, -2.09, 1.8
    assert [(c.body_a, c.body_b) for c in scene.collisions(folded)] == [
        ("lbr_iiwa_link_1", "iiwa_suction_cup")]
    assert not scene.is_valid(folded)
    # Joint 6 near its limit: links 5 and 7 apart (with link 5's mesh as one convex hull they
    # overlapped here, and the planner refused reachable descends).
    wrist = home.copy()
    wrist[5] = np.radians(118)
    assert scene.is_valid(wrist), scene.collisions(wrist)


def test_timed_trajectory_respects_every_limit(cell):
    arm = cell.arm
    velocity = np.array(arm.velocity_limits_rad_s)
    acceleration = np.array(arm.acceleration_limits_rad_s2)
    rng = np.random.default_rng(11)
    for _ in range(5):
        waypoints = rng.uniform(-1.5, 1.5, (4, arm.dof))
        trajectory = time_optimal(densify(waypoints, 0.1), velocity, acceleration)
        spline = hermite_spline(trajectory.times_s, trajectory.positions_rad,
                                trajectory.velocities_rad_s, trajectory.accelerations_rad_s2)
        times = np.linspace(0.0, trajectory.duration_s, 20000)
        assert np.all(np.abs(spline.derivative(1)(times)) <= velocity * (1 + 1e-9))
        assert np.all(np.abs(spline.derivative(2)(times)) <= acceleration * (1 + 1e-9))
        np.testing.assert_allclose(trajectory.positions_rad[0], waypoints[0])
        np.testing.assert_allclose(trajectory.positions_rad[-1], waypoints[-1])
        assert np.all(trajectory.velocities_rad_s[[0, -1]] == 0.0)
        # Time-optimal: some joint uses most of its velocity or acceleration somewhere.
        ratio = max(np.max(np.abs(spline.derivative(1)(times)) / velocity),
                    np.max(np.abs(spline.derivative(2)(times)) / acceleration))
        assert ratio > 0.8
        assert trajectory.ideal_duration_s <= trajectory.duration_s


def test_a_path_of_a_few_milliradians_is_timed_not_refused(cell):
    """toppra finds no timing for a path of a few mrad: a joint move re-planned from where the
    arm already stood 0.004 rad from its goal failed three times, and the soak's run with it.
    Such a path is one quintic rest-to-rest move within the limits, for either spline."""
    arm = cell.arm
    velocity = np.array(arm.velocity_limits_rad_s)
    acceleration = np.array(arm.acceleration_limits_rad_s2)
    start = np.array(arm.home_positions_rad)
    rng = np.random.default_rng(0)  # without the quintic, toppra refused 5 of these 20
    for _ in range(20):
        steps = rng.normal(size=(int(rng.integers(1, 4)), arm.dof))
        steps *= rng.uniform(0.0002, 0.003) / np.linalg.norm(steps, axis=1, keepdims=True)
        path = np.vstack([start, start + np.cumsum(steps, axis=0)])
        goal = path[-1]
        for with_accelerations in (True, False):
            trajectory = time_optimal(path, velocity, acceleration,
                                      with_accelerations=with_accelerations)
            spline = trajectory.spline()
            times = np.linspace(0.0, trajectory.duration_s, 2000)
            assert np.all(np.abs(spline.derivative(1)(times)) <= velocity)
            assert np.all(np.abs(spline.derivative(2)(times)) <= acceleration)
            np.testing.assert_allclose(trajectory.positions_rad[[0, -1]], [start, goal])
            assert np.all(trajectory.velocities_rad_s[[0, -1]] == 0.0)
            assert 0.0 < trajectory.ideal_duration_s <= trajectory.duration_s < 0.2


def line_deviation(kinematics, trajectory, start_pose, end_pose):
    """Largest distance of the tool from the start-end line [m] and angle from the commanded
    (slerped) orientation [rad] along the executed spline."""
    spline = trajectory.spline()
    axis = end_pose[:3, 3] - start_pose[:3, 3]
    length = np.linalg.norm(axis)
    axis /= length
    worst_m, worst_rad = 0.0, 0.0
    for t in np.linspace(0.0, trajectory.duration_s, 400):
        pose = kinematics.tool_pose_world(spline(t))
        offset = pose[:3, 3] - start_pose[:3, 3]
        worst_m = max(worst_m, np.linalg.norm(offset - axis * (offset @ axis)))
        worst_rad = max(worst_rad, Rotation.from_matrix(
            pose[:3, :3] @ end_pose[:3, :3].T).magnitude())
    return worst_m, worst_rad


def test_cartesian_descend_and_lift_stay_on_the_line(planner, cell):
    kinematics = planner.scene.kinematics
    names = cell.arm.joint_names
    above = planner.library.configurations["above_source"]
    top = kinematics.tool_pose_world(above)
    offset = planner.scene.bin_poses["source"].matrix[:3, :3] @ np.array([0.08, -0.05, 0.0])
    bottom = top.copy()
    bottom[:3, 3] += offset
    bottom[2, 3] = 0.06
    down = planner.plan_cartesian(CartesianRequest(names, above, (bottom,)))
    assert down.source == "cartesian"
    assert line_deviation(kinematics, down.trajectory, top, bottom)[0] < 0.002
    assert line_deviation(kinematics, down.trajectory, top, bottom)[1] < np.radians(1.0)
    end = down.trajectory.positions_rad[-1]
    up = planner.plan_cartesian(CartesianRequest(names, end, (top,), held="cube"))
    deviation_m, deviation_rad = line_deviation(kinematics, up.trajectory, bottom, top)
    assert deviation_m < 0.002 and deviation_rad < np.radians(1.0)
    # The same line at a fifth of the limits (the stir's push): slower, same path.
    slow = planner.plan_cartesian(CartesianRequest(names, above, (bottom,), speed=0.2))
    assert slow.trajectory.duration_s > 3.0 * down.trajectory.duration_s
    assert line_deviation(kinematics, slow.trajectory, top, bottom)[0] < 0.002
    peak = np.max(np.abs(slow.trajectory.velocities_rad_s), axis=0)
    assert np.all(peak <= 0.2 * planner.velocity_limits + 1e-6), peak


def test_via_reaches_the_first_waypoint_by_a_joint_move_from_above_and_then_goes_straight(
        planner, cell):
    """From over the target bin straight to just above a pick in the source bin (via
    above_source): at the first waypoint in the posture the line from above_source reaches it
    in, the tool never lower than that waypoint before it, then on the straight line down, and
    sooner than going over above_source and down from there."""
    kinematics = planner.scene.kinematics
    names = cell.arm.joint_names
    configurations = planner.library.configurations
    above_source, above_target = configurations["above_source"], configurations["above_target"]
    offset = planner.scene.bin_poses["source"].matrix[:3, :3] @ np.array([0.08, -0.05, 0.0])
    pre = kinematics.tool_pose_world(above_source)
    pre[:3, 3] += offset
    pre[2, 3] = 0.16
    contact = pre.copy()
    contact[2, 3] = 0.08
    approach = planner.plan_cartesian(CartesianRequest(names, above_target, (pre, contact),
                                                       via="above_source")).trajectory
    np.testing.assert_allclose(approach.positions_rad[0], above_target, atol=1e-9)
    np.testing.assert_allclose(kinematics.tool_pose_world(approach.positions_rad[-1]), contact,
                               atol=2e-3)
    usual = planner.plan_cartesian(CartesianRequest(names, above_source, (pre, contact)))
    corner = usual.trajectory.positions_rad[
        int(np.argmin([np.linalg.norm(kinematics.tool_pose_world(q)[:3, 3] - pre[:3, 3])
                       for q in usual.trajectory.positions_rad]))]
    at_rest = np.flatnonzero(np.all(np.abs(approach.velocities_rad_s) < 1e-9, axis=1))
    reached = [k for k in at_rest if 0 < k < len(approach.times_s) - 1]
    assert reached, "the arm comes to rest at the first waypoint"
    np.testing.assert_allclose(approach.positions_rad[reached[0]], corner, atol=0.01)
    on_the_way = approach.spline()(np.linspace(0.0, approach.times_s[reached[0]], 400))
    heights = np.array([kinematics.tool_pose_world(q)[2, 3] for q in on_the_way])
    assert np.min(heights) >= pre[2, 3] - 2e-3
    axis = (contact[:3, 3] - pre[:3, 3]) / np.linalg.norm(contact[:3, 3] - pre[:3, 3])
    for q in approach.spline()(np.linspace(approach.times_s[reached[0]], approach.duration_s,
                                           50)):
        offset = kinematics.tool_pose_world(q)[:3, 3] - pre[:3, 3]
        assert np.linalg.norm(offset - axis * (offset @ axis)) < 0.002  # on the line down
    back = planner.plan_joint(JointRequest(names, above_target, above_source)).trajectory
    assert approach.duration_s < back.duration_s + usual.trajectory.duration_s - 0.3
    with pytest.raises(PlanningFailed, match="via='nowhere' is not a named configuration"):
        planner.plan_cartesian(CartesianRequest(names, above_target, (pre,), via="nowhere"))


def test_a_blended_corner_is_taken_without_stopping_and_within_the_blend_distance(
        planner, cell):
    """blend_m: the descend from above the source bin (and the approach via above_source)
    does not stop just above the pick; it leaves the first line, and joins the line down, no
    more than blend_m of tool travel from that corner, is on the lines elsewhere, ends at the
    contact pose exactly, and is sooner than the same motion at rest at the corner."""
    kinematics = planner.scene.kinematics
    names = cell.arm.joint_names
    configurations = planner.library.configurations
    above = configurations["above_source"]
    top = kinematics.tool_pose_world(above)
    offset = planner.scene.bin_poses["source"].matrix[:3, :3] @ np.array([0.08, -0.05, 0.0])
    pre = top.copy()
    pre[:3, 3] += offset
    pre[2, 3] = 0.16
    contact = pre.copy()
    contact[2, 3] = 0.08
    blend_m = 0.02
    for start, via in ((above, ""), (configurations["above_target"], "above_source")):
        at_rest = planner.plan_cartesian(CartesianRequest(names, start, (pre, contact),
                                                          via=via)).trajectory
        rounded = planner.plan_cartesian(CartesianRequest(names, start, (pre, contact),
                                                          via=via, blend_m=blend_m)).trajectory
        np.testing.assert_allclose(rounded.positions_rad[0], start, atol=1e-9)
        np.testing.assert_allclose(kinematics.tool_pose_world(rounded.positions_rad[-1]),
                                   contact, atol=2e-3)
        speed = np.max(np.abs(rounded.velocities_rad_s[1:-1]), axis=1)
        assert np.all(speed > 1e-3), f"{via or 'line'}: the arm stops on the way"
        assert rounded.duration_s < at_rest.duration_s - 0.05, (via, rounded.duration_s,
                                                                at_rest.duration_s)
        axis = (contact[:3, 3] - pre[:3, 3]) / np.linalg.norm(contact[:3, 3] - pre[:3, 3])
        lowest_off_line_m = np.inf
        for q in rounded.spline()(np.linspace(0.0, rounded.duration_s, 600)):
            xyz = kinematics.tool_pose_world(q)[:3, 3]
            from_pre = xyz - pre[:3, 3]
            off_line_m = np.linalg.norm(from_pre - axis * (from_pre @ axis))
            if from_pre @ axis > 0.0 and off_line_m > 0.002:  # below the corner, off the line
                assert np.linalg.norm(from_pre) <= blend_m + 2e-3, (via, from_pre)
                lowest_off_line_m = min(lowest_off_line_m, float(xyz[2]))
        assert lowest_off_line_m >= pre[2, 3] - blend_m - 2e-3
        if not via:  # from above the source bin: on the two lines but near the corner
            deviation_m, _ = line_deviation(kinematics, rounded, top, pre)
            assert deviation_m > 0.002  # the first line is left ...
            for q in rounded.spline()(np.linspace(0.0, rounded.duration_s, 600)):
                xyz = kinematics.tool_pose_world(q)[:3, 3]
                off_m = min(segment_distance(xyz, top[:3, 3], pre[:3, 3]),
                            segment_distance(xyz, pre[:3, 3], contact[:3, 3]))
                if off_m > 0.002:  # ... only within blend_m of the corner
                    assert np.linalg.norm(xyz - pre[:3, 3]) <= blend_m + 2e-3


def segment_distance(point, a, b) -> float:
    t = np.clip((point - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return float(np.linalg.norm(point - (a + t * (b - a))))


def test_a_held_box_leaning_on_a_wall_is_lifted_along_it_but_not_into_it(planner, cell):
    """Perceived 3 mm into the source bin's wall it leans on (a pose a few mm off): lifted
    straight up it slides along the wall, no deeper, and the lift is planned; lifted on a line
    that leans into the wall, it goes deeper, and that is a collision past the first 2 cm."""
    names = cell.arm.joint_names
    kinematics = planner.scene.kinematics
    above = planner.library.configurations["above_source"]
    source = planner.scene.bin_poses["source"]
    rotation = source.matrix[:3, :3]
    wall_x = 0.5 * source.inner_size_m[0]
    length, hang = 0.10, 0.06
    start = kinematics.tool_pose_world(above)
    start[:3, 3] = source.matrix[:3, 3] + rotation @ np.array(
        [wall_x - 0.5 * length + 0.003, 0.0, 0.0])
    start[2, 3] = cell.bins["source"].floor_thickness_m + hang + 0.02
    start[:3, :3] = rotation @ np.diag([1.0, -1.0, -1.0])  # tool x along the bin's length
    down = planner.plan_cartesian(CartesianRequest(names, above, (start,)))
    end = down.trajectory.positions_rad[-1]
    held = f"box:{length},0.06,{hang},0"
    planner.scene.attach(planner._attached(held))
    try:
        assert "source_bin" in planner.scene.held_resting_on(end)  # it leans on the wall
    finally:
        planner.scene.attach(None)
    up = start.copy()
    up[2, 3] += 0.2
    lift = planner.plan_cartesian(CartesianRequest(names, end, (up,), held=held))
    assert lift.trajectory.duration_s > 0
    into = up.copy()
    into[:3, 3] += rotation @ np.array([0.03, 0.0, 0.0])  # 3 cm toward the wall at the top
    with pytest.raises(PlanningFailed, match="held held box - source_bin"):
        planner.plan_cartesian(CartesianRequest(names, end, (into,), held=held))


def test_held_box_of_a_known_grasp_lifts_where_the_envelope_cannot(planner, cell):
    """A flat cereal box on the floor, lifted by its top: the grasp-agnostic cylinder of the
    catalogue object would reach 20 cm below the cup, into the floor; the box it really is
    does not."""
    names = cell.arm.joint_names
    above = planner.library.configurations["above_source"]
    top = planner.scene.kinematics.tool_pose_world(above)
    bottom = top.copy()
    bottom[2, 3] = cell.bins["source"].floor_thickness_m + 0.05
    down = planner.plan_cartesian(CartesianRequest(names, above, (bottom,)))
    end = down.trajectory.positions_rad[-1]
    with pytest.raises(PlanningFailed, match="held cereal_box"):
        planner.plan_cartesian(CartesianRequest(names, end, (top,), held="cereal_box"))
    lift = planner.plan_cartesian(CartesianRequest(names, end, (top,), held="box:0.2,0.14,0.05"))
    assert lift.source == "cartesian"
    with pytest.raises(PlanningFailed, match="box:X,Y,Z"):
        planner.plan_cartesian(CartesianRequest(names, end, (top,), held="box:0.2,nan,0.05"))


def test_a_held_box_turned_by_its_yaw_is_checked_as_turned(planner, cell):
    """A long thin box held 4 cm from a wall: lying along the wall it is clear, turned a
    quarter it reaches through it; the fourth value of box: turns it about the cup's axis."""
    from planner_node.planning_scene import AttachedBody

    names = cell.arm.joint_names
    scene = planner.scene
    above = planner.library.configurations["above_source"]
    top = scene.kinematics.tool_pose_world(above)
    bin_pose = scene.bin_poses["source"]
    bin_x = bin_pose.matrix[:3, 0]
    low = top.copy()
    low[:3, 3] = transform_points(bin_pose.matrix, np.array(
        [[0.0, bin_pose.inner_size_m[1] / 2 - 0.04, 0.0]]))[0]
    low[2, 3] = cell.bins["source"].floor_thickness_m + 0.08
    end = planner.plan_cartesian(CartesianRequest(names, above, (low,))).trajectory \
        .positions_rad[-1]
    along_deg = np.degrees(np.arctan2(bin_x @ top[:3, 1], bin_x @ top[:3, 0]))
    previous = scene.attached
    try:
        for yaw_deg, clear in ((along_deg, True), (along_deg + 90.0, False)):
            scene.attach(AttachedBody.box("held box", 0.30, 0.04, 0.05, np.radians(yaw_deg)))
            hits = [c for c in scene.collisions(end, 0.0) if "source_bin" in str(c)]
            assert (not hits) == clear, (yaw_deg, hits)
    finally:
        scene.attach(previous)
    with pytest.raises(PlanningFailed, match="YAW_DEG"):
        planner.plan_cartesian(CartesianRequest(names, end, (top,),
                                                held="box:0.2,0.14,0.05,nan"))


def test_cartesian_failure_reports_the_fraction(planner, cell):
    names = cell.arm.joint_names
    above = planner.library.configurations["above_source"]
    through_floor = planner.scene.kinematics.tool_pose_world(above)
    through_floor[2, 3] = -0.05
    with pytest.raises(PlanningFailed) as failure:
        planner.plan_cartesian(CartesianRequest(names, above, (through_floor,)))
    assert 0.5 < failure.value.fraction < 1.0
    assert "collision" in failure.value.reason and "source_bin" in failure.value.reason


def test_precomputed_lookup_and_online_plan(planner, cell):
    names = cell.arm.joint_names
    configurations = planner.library.configurations
    transfer = planner.plan_joint(JointRequest(names, configurations["above_source"],
                                               configurations["above_target"], "envelope"))
    assert transfer.source == "precomputed"
    assert transfer.planning_time_s < 0.005
    goal = configurations["above_target"] + np.array([0.2, 0.1, 0.0, 0.1, 0.0, -0.1, 0.3])
    online = planner.plan_joint(JointRequest(names, configurations["above_source"], goal))
    assert online.source == "online"
    np.testing.assert_allclose(online.trajectory.positions_rad[-1], goal)


def test_a_precomputed_motion_at_a_lower_speed_keeps_its_path_within_the_lower_limits(
        planner, cell):
    names = cell.arm.joint_names
    configurations = planner.library.configurations
    request = (names, configurations["above_source"], configurations["above_target"],
               "envelope")
    full = planner.plan_joint(JointRequest(*request)).trajectory
    half = planner.plan_joint(JointRequest(*request, speed=0.5)).trajectory
    assert half.duration_s > 1.5 * full.duration_s
    assert np.all(np.abs(half.velocities_rad_s) <= 0.5 * planner.velocity_limits + 1e-6)
    np.testing.assert_allclose(half.positions_rad[[0, -1]], full.positions_rad[[0, -1]],
                               atol=1e-9)
    # The same path: every point of the slow one lies on the fast one's polyline.
    gaps = [np.min(np.linalg.norm(full.positions_rad - q, axis=1)) for q in half.positions_rad]
    assert max(gaps) < 0.05


@pytest.mark.parametrize("start, goal, held, reason", [
    ("home", "nan", "none", "NaN"),
    ("home", "outside", "none", "outside its limits"),
    ("home", "floor", "none", "in collision"),
    ("home", "above_target", "anvil", "not 'none', 'envelope'"),
])
def test_bad_joint_requests_fail_with_their_reason(planner, cell, start, goal, held, reason):
    configurations = dict(planner.library.configurations)
    home = configurations["home"]
    configurations["nan"] = home * np.nan
    configurations["outside"] = home + np.array([0, 0, 0, 0, 0, 0, 4.0])
    source = cell.bins["source"].nominal
    configurations["floor"] = solve_with_restarts(
        planner.scene.kinematics, down_pose((*source.center_xy_m, -0.02)), home,
        planner.scene.lower_rad, planner.scene.upper_rad)
    with pytest.raises(PlanningFailed, match=reason):
        planner.plan_joint(JointRequest(cell.arm.joint_names, configurations[start],
                                        configurations[goal], held))


def test_wrong_joint_names_fail(planner, cell):
    home = planner.library.configurations["home"]
    with pytest.raises(PlanningFailed, match="not the arm's joints"):
        planner.plan_joint(JointRequest(("a", "b"), home[:2], home[:2]))


def test_cache_key_follows_the_bin_poses(cell, tmp_path):
    first = MotionPlanner(cell, PlannerSettings(library=SMALL_LIBRARY))
    report = first.prepare_library(str(tmp_path), log=lambda _: None).report
    again = first.prepare_library(str(tmp_path), log=lambda _: None).report
    first.close()
    # Between the high named configurations every straight joint segment is free: no RRT* run.
    assert report.source == "planned" and report.motions == 6
    assert report.direct_motions == 3 and report.rrt_star_runs == 0
    assert again.source == "cache" and again.rrt_star_runs == 0 and again.key == report.key
    nominal = cell.bins["source"].nominal
    moved = BinPose((nominal.center_xy_m[0] + 0.02, nominal.center_xy_m[1]), nominal.yaw_rad,
                    nominal.inner_size_m)
    second = MotionPlanner(cell, PlannerSettings(library=SMALL_LIBRARY),
                           {"source": moved, "target": cell.bins["target"].nominal})
    other = second.prepare_library(str(tmp_path), log=lambda _: None).report
    second.close()
    assert other.key != report.key and other.source == "planned"


def test_bins_placed_after_the_scene_is_built_plan_as_bins_given_at_its_start(cell, tmp_path):
    """The planner node builds its scene with the nominal bins while perception's measured ones
    are on their way, then places them: the same collisions and the same library as a planner
    made with the measured bins, and not the nominal scene's."""
    nominal = cell.bins["source"].nominal
    moved = {"source": BinPose((nominal.center_xy_m[0] + 0.08, nominal.center_xy_m[1] - 0.05),
                               nominal.yaw_rad + 0.3, nominal.inner_size_m)}
    given = MotionPlanner(cell, PlannerSettings(library=SMALL_LIBRARY),
                          {**moved, "target": cell.bins["target"].nominal})
    placed = MotionPlanner(cell, PlannerSettings(library=SMALL_LIBRARY))
    unmoved = PlanningScene(cell)
    try:
        with pytest.raises(ValueError, match="no bins named .'bench'."):
            placed.place_bins({"bench": nominal})
        placed.place_bins(moved)
        rng = np.random.default_rng(3)
        differs = 0
        for _ in range(400):
            q = rng.uniform(placed.scene.lower_rad, placed.scene.upper_rad)
            hits = sorted(c.body_b for c in placed.scene.collisions(q, 0.0))
            assert hits == sorted(c.body_b for c in given.scene.collisions(q, 0.0)), q
            differs += hits != sorted(c.body_b for c in unmoved.collisions(q, 0.0))
        assert differs > 0
        key = placed.prepare_library(str(tmp_path), log=lambda _: None).report.key
        assert key == given.prepare_library(str(tmp_path), log=lambda _: None).report.key
    finally:
        for closing in (given, placed, unmoved):
            closing.close()


def test_bins_that_move_under_a_prepared_library_are_planned_against(cell, tmp_path):
    """A scene reset moves the bins, or a bin is swapped, while the planner runs: it plans
    against them where they are now. A library motion still clear of them stays precomputed;
    one that reaches into them is given up, said so, and never given again."""
    logged = []
    planner = MotionPlanner(cell, PlannerSettings(library=SMALL_LIBRARY), log=logged.append)
    try:
        configurations = planner.prepare_library(str(tmp_path), log=lambda _: None).configurations
        names = tuple(cell.arm.joint_names)

        def plan(start, goal):
            return planner.plan_joint(JointRequest(names, configurations[start],
                                                   configurations[goal]))

        assert plan("home", "above_source").source == "precomputed"
        nominal = {name: cell.bins[name].nominal for name in cell.bins}
        assert planner.place_bins(nominal) == []  # where they were: nothing to check again
        # A taller source bin, set down with a wall right under the tool over its old centre.
        source = nominal["source"]
        yaw = source.yaw_rad
        wall_xy = np.array(source.center_xy_m) - 0.5 * source.inner_size_m[0] * np.array(
            [np.cos(yaw), np.sin(yaw)])
        swapped = BinPose(tuple(wall_xy), yaw, (source.inner_size_m[0], source.inner_size_m[1],
                                                source.inner_size_m[2] + 0.3))
        assert planner.place_bins({"source": swapped}) == ["source"]
        assert plan("home", "above_target").source == "precomputed"  # clear of it
        assert logged == []
        with pytest.raises(PlanningFailed, match="goal configuration"):
            plan("home", "above_source")  # planned online: its goal is inside the new wall
        assert len(logged) == 1 and "home -> above_source" in logged[0]
        assert planner.library.motion("home", "above_source") is None
        planner.place_bins(nominal)  # back where the library was planned: clear again
        assert plan("home", "above_source").source == "online"
    finally:
        planner.close()


def test_the_self_collision_matrix_is_sampled_once_and_read_from_the_cache_after(
        cell, tmp_path, monkeypatch):
    """A respawned planner answered 1.3-1.9 s later for sampling it again: it is kept in the
    cache directory, read back as sampled, and sampled again when the file is unreadable."""
    first = PlanningScene(cell, cache_dir=str(tmp_path))
    sampled = list(first._self_pairs)
    first.close()
    (stored,) = tmp_path.glob("self_collision_*.json")
    assert sampled and len(sampled) < len(first._link_names) ** 2

    def sample_again(self):
        raise AssertionError("sampled again with the matrix in the cache")
    with monkeypatch.context() as patch:
        patch.setattr(PlanningScene, "_checked_self_pairs", sample_again)
        again = PlanningScene(cell, cache_dir=str(tmp_path))
        assert again._self_pairs == sampled
        again.close()
    stored.write_text("{not json")
    mended = PlanningScene(cell, cache_dir=str(tmp_path))
    assert mended._self_pairs == sampled
    mended.close()
    assert json.loads(stored.read_text())["pairs"] == [list(p) for p in sampled]


def test_a_library_build_asked_to_stop_stops_between_pairs_and_stores_nothing(cell, tmp_path):
    planned = []

    def log(line):
        planned.append(line)

    planner = MotionPlanner(cell, PlannerSettings(library=SMALL_LIBRARY))
    try:
        with pytest.raises(PlanningStopped, match="stopped before"):
            planner.prepare_library(str(tmp_path), log=log,
                                    should_stop=lambda: len(planned) >= 1)
    finally:
        planner.close()
    assert len(planned) == 1 and not list(tmp_path.iterdir())


@pytest.mark.parametrize("algorithm", ["rrt_star", "rrt_connect"])
def test_a_free_straight_segment_is_returned_and_a_blocked_one_is_planned_around(algorithm):
    """A wall across the middle of a 2-D square: with the segment free, ``direct_first`` gives
    it; with the wall there (a gap at the top), the path goes through the gap."""
    lower, upper = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    start, goal = np.array([-0.8, 0.0]), np.array([0.8, 0.0])

    def walled(q):
        return not (abs(q[0]) < 0.05 and q[1] < 0.6)

    free = plan_joint_path(start, goal, lower, upper, lambda q: True, algorithm, 0.5,
                           direct_first=True)
    assert free.algorithm == DIRECT and len(free.waypoints_rad) == 2
    assert free.length_rad == pytest.approx(1.6)
    around = plan_joint_path(start, goal, lower, upper, walled, algorithm, 0.5,
                             direct_first=True)
    assert around.algorithm == algorithm
    np.testing.assert_allclose(around.waypoints_rad[[0, -1]], [start, goal])
    # Every state between the checked ones clears the wall but for a corner cut shorter than
    # half the check's 0.01 rad step (discrete motion checking; padding covers it in the cell).
    dense = densify(around.waypoints_rad, 0.001)
    assert not any(abs(q[0]) < 0.045 and q[1] < 0.595 for q in dense)
    assert around.length_rad > 2 * np.hypot(0.75, 0.6)  # at least over the wall's top


def test_request_options():
    assert parse_options("").held == "none"
    options = parse_options("held=envelope; start=planned;budget_s=0.5")
    assert (options.held, options.start, options.budget_s) == ("envelope", "planned", 0.5)
    assert options.speed == 1.0 and parse_options("speed=0.15").speed == 0.15
    assert options.via == "" and parse_options("via=above_source").via == "above_source"
    assert options.blend_m == 0.0 and parse_options("blend_m=0.02").blend_m == 0.02
    for bad, message in (("held", "not key=value"), ("pace=2", "unknown option"),
                         ("speed=2", "speed='2'"), ("speed=0", "speed='0'"),
                         ("blend_m=0.2", r"blend_m='0.2' is not a number in \[0, 0.05\]"),
                         ("blend_m=-0.01", "blend_m='-0.01'"),
                         ("start=later", "start='later'"), ("budget_s=nan", "budget_s")):
        with pytest.raises(RequestError, match=message):
            parse_options(bad)


def test_request_pairer_pairs_by_id_in_any_order_and_expires():
    pairer = RequestPairer(timeout_s=1.0)
    assert pairer.add_waypoints("1.000000001", "w1", 0.0) is None
    assert pairer.add_start("2.000000000", "s2", 0.1) is None
    assert pairer.add_start("1.000000001", "s1", 0.2) == ("w1", "s1")
    assert pairer.add_waypoints("2.000000000", "w2", 0.3) == ("w2", "s2")
    assert pairer.add_waypoints("3.000000000", "w3", 0.4) is None
    assert pairer.expire(1.0) == []
    assert pairer.expire(1.5) == [("3.000000000", "start state")]
    assert pairer.add_start("3.000000000", "s3", 1.6) is None


def test_bin_poses_read_back_from_perceptions_markers(cell):
    """What perception publishes on perception/bins is what the planner plans with."""
    from cell_core.bin_markers import bin_poses_from_markers
    from perception_node.bin_detection import BinEstimate
    from perception_node.node import _bin_marker

    measured = {"source": BinPose((0.4412, -0.3598), 0.91, (0.452, 0.318, 0.16)),
                "target": BinPose((0.4288, 0.3711), 2.20, (0.431, 0.327, 0.16))}
    markers = [_bin_marker(name, BinEstimate(name, pose, 500, 0.001), cell.bins[name], index,
                           None, "world") for index, (name, pose) in enumerate(measured.items())]
    for marker in markers:
        marker.header.stamp = type(marker.header.stamp)()
    parsed = bin_poses_from_markers(markers, cell)
    assert set(parsed) == {"source", "target"}
    for name, pose in measured.items():
        np.testing.assert_allclose(parsed[name].center_xy_m, pose.center_xy_m, atol=6e-4)
        assert abs(parsed[name].yaw_rad - pose.yaw_rad) < np.radians(0.06)
        np.testing.assert_allclose(parsed[name].inner_size_m, pose.inner_size_m, atol=6e-4)
    markers[0].text = "elsewhere rim_points=1"
    assert set(bin_poses_from_markers(markers, cell)) == {"target"}


def test_held_shapes_are_made_once_and_the_world_is_rebuilt_past_the_bound(cell):
    """PyBullet never frees a collision shape on removeBody: a body per attach grew the
    planner 3.3 kB each time (15 % over a 1000-pick soak). A shape held before is made once, and
    past MAX_HELD_SHAPES new shapes the client is reset and the world built again, after
    which the same queries give the same answers."""
    from planner_node.planning_scene import MAX_HELD_SHAPES, AttachedBody

    scene = PlanningScene(cell)
    try:
        home = np.array(cell.arm.home_positions_rad)
        tool_z_m = scene.kinematics.tool_pose_world(home)[2, 3]
        reaching = AttachedBody.box("to the table", 0.05, 0.05, tool_z_m + 0.05)
        short = AttachedBody("short", 0.02, 0.02)

        def held_hits():
            return sorted(c.body_b for c in scene.collisions(home, 0.0)
                          if c.body_a.startswith("held"))

        scene.attach(reaching)
        assert held_hits() == ["table"]
        scene.attach(short)
        assert held_hits() == []
        bodies = scene.client.getNumBodies()
        for _ in range(3):  # the same shapes again: nothing new in the client
            scene.attach(reaching)
            scene.attach(short)
        assert scene.client.getNumBodies() == bodies and scene.world_builds == 1
        for k in range(MAX_HELD_SHAPES):
            scene.attach(AttachedBody.box("small", 0.02, 0.02, 0.02 + 0.0001 * k))
        assert scene.world_builds == 2
        assert scene.client.getNumBodies() < bodies + MAX_HELD_SHAPES
        scene.attach(reaching)
        assert held_hits() == ["table"]
        scene.attach(None)
        assert held_hits() == [] and not scene.is_valid(home + 10.0)
        assert scene.is_valid(home) == (not scene.collisions(home))
    finally:
        scene.close()


def test_a_failed_request_is_described_well_enough_to_plan_it_again_offline():
    down = np.eye(4)
    down[:3, :3] = np.diag([1.0, -1.0, -1.0])
    down[:3, 3] = (0.61234, -0.03, 0.2)
    tilted = down.copy()
    tilted[:3, :3] = Rotation.from_euler("x", 30, degrees=True).as_matrix() @ down[:3, :3]
    text = describe_request(np.array([0.1, -0.25, 0, 1, 0, 0, 0.5]), [down, tilted],
                            "cartesian")
    assert text == ("start [rad] 0.1000, -0.2500, 0.0000, 1.0000, 0.0000, 0.0000, 0.5000; "
                    "waypoints [m, deg] (0.6123, -0.0300, 0.2000) tilt 0.0; "
                    "(0.6123, -0.0300, 0.2000) tilt 30.0")
    assert describe_request([0.0, 1.5], [0.25, -1.0], "joint") == \
        "start [rad] 0.0000, 1.5000; goal [rad] 0.2500, -1.0000"
