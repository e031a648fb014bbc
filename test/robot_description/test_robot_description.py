"""The robot-description check, run before any simulation test (conftest orders it first):
the model loads, and its joints and limits are the ones the cell description promises."""

from __future__ import annotations

import math
import pathlib

import numpy as np
import pybullet
import pytest
from pybullet_utils.bullet_client import BulletClient

from cell_core.robot_model import joint_position_limits, read_urdf_joints, write_arm_with_tool_urdf

IIWA14_VELOCITY_DEG_S = (85, 85, 100, 75, 130, 135, 135)
IIWA14_POSITION_DEG = (170, 120, 170, 120, 170, 120, 175)


def test_description_has_the_real_iiwa14_limits(cell):
    arm = cell.arm
    assert arm.joint_names == tuple(f"lbr_iiwa_joint_{i}" for i in range(1, 8))
    np.testing.assert_allclose(np.degrees(arm.velocity_limits_rad_s), IIWA14_VELOCITY_DEG_S)
    np.testing.assert_allclose(arm.acceleration_limits_rad_s2, [10.0] * 7)


def test_urdf_joints_and_limits_match_the_description(cell):
    arm = cell.arm
    joints = {j.name: j for j in read_urdf_joints(arm.urdf_path)}
    for name, velocity in zip(arm.joint_names, arm.velocity_limits_rad_s, strict=True):
        assert joints[name].joint_type == "revolute"
        assert joints[name].velocity_rad_s == pytest.approx(velocity, abs=1e-5)
    limits = np.degrees(np.array(joint_position_limits(arm)))
    np.testing.assert_allclose(limits[:, 1], IIWA14_POSITION_DEG, atol=0.01)
    np.testing.assert_allclose(limits[:, 0], -np.array(IIWA14_POSITION_DEG), atol=0.01)


def test_arm_with_tool_loads_in_pybullet_with_the_tool_frame_at_the_lip(cell):
    arm = cell.arm
    client = BulletClient(pybullet.DIRECT)
    try:
        body = client.loadURDF(write_arm_with_tool_urdf(arm), useFixedBase=True)
        infos = [client.getJointInfo(body, j) for j in range(client.getNumJoints(body))]
        movable = [i[1].decode() for i in infos if i[2] == pybullet.JOINT_REVOLUTE]
        assert tuple(movable) == arm.joint_names
        for info in infos:
            if info[2] == pybullet.JOINT_REVOLUTE:
                index = arm.joint_names.index(info[1].decode())
                assert info[11] == pytest.approx(arm.velocity_limits_rad_s[index], abs=1e-5)
        links = {i[12].decode(): i[0] for i in infos}
        flange = client.getLinkState(body, links[arm.flange_link], computeForwardKinematics=1)
        tool = client.getLinkState(body, links[arm.tool_frame], computeForwardKinematics=1)
        distance = np.linalg.norm(np.subtract(tool[4], flange[4]))
        expected = arm.tool_mount.translation_m[2] + arm.end_effector.flange_to_tool_m
        assert distance == pytest.approx(expected, abs=1e-6)
        # Home is inside the limits and points the cup down.
        lower, upper = np.array(joint_position_limits(arm)).T
        assert np.all(np.array(arm.home_positions_rad) > lower)
        assert np.all(np.array(arm.home_positions_rad) < upper)
        assert not math.isnan(distance)
    finally:
        client.disconnect()


def _obj_vertices(path) -> np.ndarray:
    with open(path) as obj:
        return np.array([[float(v) for v in line.split()[1:4]] for line in obj
                         if line.startswith("v ")])


def test_link_5_collides_as_convex_pieces_that_cover_its_mesh_and_clear_link_7(cell):
    """PyBullet collides a mesh as its one convex hull, and link 5's hull fills the hollow where
    joint 6 sits: with it, links 5 and 7 overlapped for |q6| > ~111 deg. The URDF gives link 5
    a convex decomposition instead; it must still enclose the whole mesh (a piece that left
    part of the link out would let the planner drive that part into a bin), and links 5 and 7
    must stay apart over joint 6's whole range, as on the real arm."""
    arm = cell.arm
    meshes = pathlib.Path(arm.urdf_path).parent / "meshes"
    client = BulletClient(pybullet.DIRECT)
    try:
        pieces = client.createMultiBody(0, client.createCollisionShape(
            pybullet.GEOM_MESH, fileName=str(meshes / "link_5_collision.obj")), -1, (0, 0, 0))
        probe = client.createMultiBody(0, client.createCollisionShape(
            pybullet.GEOM_SPHERE, radius=1e-4), -1, (0, 0, 0))
        outside_m = []
        for vertex in _obj_vertices(meshes / "link_5.obj"):
            client.resetBasePositionAndOrientation(probe, vertex.tolist(), (0, 0, 0, 1))
            points = client.getClosestPoints(probe, pieces, 0.01)
            outside_m.append(min(p[8] for p in points) + 1e-4 if points else 0.01)
        assert max(outside_m) < 0.0005, f"a vertex of link 5 lies {max(outside_m):.4f} m out"

        body = client.loadURDF(write_arm_with_tool_urdf(arm), useFixedBase=True)
        links = {client.getJointInfo(body, j)[12].decode(): j
                 for j in range(client.getNumJoints(body))}
        joints = [links[name.replace("joint", "link")] for name in arm.joint_names]
        lower, upper = np.array(joint_position_limits(arm))[5]
        clearance_m = []
        for q6 in np.linspace(lower, upper, 25):
            for q7 in (-1.5, 0.0, 1.5):
                for joint, q in zip(joints, [*arm.home_positions_rad[:5], q6, q7], strict=True):
                    client.resetJointState(body, joint, q)
                points = client.getClosestPoints(body, body, 0.05, links["lbr_iiwa_link_5"],
                                                 links["lbr_iiwa_link_7"])
                clearance_m.append(min(p[8] for p in points) if points else 0.05)
        assert min(clearance_m) > 0.005, f"links 5 and 7 come to {min(clearance_m):.4f} m"
    finally:
        client.disconnect()
