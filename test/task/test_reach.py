"""The wrist's reach (task_node/reach.py) against the arm's own kinematics and the planner's IK."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cell_core.arm_controller import joint_limits_for
from cell_core.description import load_cell_description
from cell_core.kinematics import ArmKinematics
from planner_node.inverse_kinematics import IkFailure, solve_with_restarts
from task_node.reach import STRETCH_MARGIN_M, ReachShapeError, WristReach


@pytest.fixture(scope="module")
def arm():
    cell = load_cell_description()
    limits = joint_limits_for(cell)
    kinematics = ArmKinematics(cell.arm)
    return kinematics, limits, WristReach.of(kinematics, limits.lower_rad, limits.upper_rad)


def test_the_shell_is_the_iiwas_shoulder_elbow_and_wrist(arm):
    _, _, reach = arm
    # LBR iiwa 14 R820: shoulder 0.36 m up, upper arm 0.42 m, forearm 0.40 m, joint 4 to
    # +-120 deg; the wrist centre 0.081 m behind the flange's tool mount, and the tool (0.045
    # mount + 0.16 extrusion + 0.02 cup) ahead of that.
    np.testing.assert_allclose(reach.shoulder_world, [0.0, 0.0, 0.36], atol=1e-9)
    assert reach.wrist_from_tool_m == pytest.approx(0.081 + 0.045 + 0.16 + 0.02, abs=1e-9)
    folded = np.sqrt(0.42**2 + 0.40**2 - 2 * 0.42 * 0.40 * np.cos(np.radians(60.0)))
    assert reach.inner_m == pytest.approx(folded, abs=1e-9)
    assert reach.outer_m == pytest.approx(0.42 + 0.40 - 0.01, abs=1e-9)


def test_every_pose_the_arm_reaches_lies_within_the_shell(arm):
    """Sound: no pose the arm takes is put off, but for the stretched arm's last centimetre
    (the margin the planner's IK steps jump in)."""
    kinematics, limits, reach = arm
    rng = np.random.default_rng(7)
    samples = [rng.uniform(limits.lower_rad, limits.upper_rad) for _ in range(2000)]
    beyond = np.array([reach.beyond_m(kinematics.tool_pose_world(q)) for q in samples])
    bent = np.array([abs(q[3]) > 0.35 for q in samples])  # the elbow bent off the stretch
    assert beyond[bent].max() <= 1e-9
    assert beyond.max() <= STRETCH_MARGIN_M + 1e-9
    # ... and tight: random postures come within 2 mm of the folded limit.
    assert beyond[bent].max() > -0.002


def _leaning(xy, z_m, toward_base: bool):
    """A tool pose over the source bin's side, its axis 35 deg off down, leaning its top (the
    wrist) toward the base, the tool pointing outward, or away from it."""
    radial = np.array([*xy, 0.0]) / np.linalg.norm(xy)
    axis = np.cross([0.0, 0.0, 1.0], radial)  # horizontal, across the radial direction
    angle = np.radians(-35.0 if toward_base else 35.0)
    down = np.diag([1.0, -1.0, -1.0])
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec(angle * axis).as_matrix() @ down
    pose[:3, 3] = (*xy, z_m)
    return pose


@pytest.mark.parametrize("xy, toward_base", [((0.29, -0.29), True), ((0.53, -0.46), False)])
def test_a_pose_beyond_the_shell_has_no_ik_solution(arm, xy, toward_base):
    kinematics, limits, reach = arm
    pose = _leaning(np.array(xy), 0.10, toward_base)
    assert reach.beyond_m(pose) > 0.01
    with pytest.raises(IkFailure):
        solve_with_restarts(kinematics, pose, np.zeros(7), limits.lower_rad, limits.upper_rad,
                            restarts=40)
    # The same point approached straight down is within it, and reached.
    down = pose.copy()
    down[:3, :3] = np.diag([1.0, -1.0, -1.0])
    assert reach.beyond_m(down) < 0.0
    solve_with_restarts(kinematics, down, np.zeros(7), limits.lower_rad, limits.upper_rad,
                        restarts=40)


def test_an_arm_without_a_spherical_wrist_is_refused(arm):
    kinematics, limits, _ = arm

    class Offset:  # the tool 2 cm off the wrist's axis
        def chain_points_world(self, q):
            return kinematics.chain_points_world(q)

        def tool_pose_world(self, q):
            pose = kinematics.tool_pose_world(q)
            pose[:3, 3] += 0.02 * pose[:3, 0]
            return pose

    with pytest.raises(ReachShapeError, match="off the tool's axis"):
        WristReach.of(Offset(), limits.lower_rad, limits.upper_rad)
