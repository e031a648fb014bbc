"""PyBullet bodies of the cell description: table, bins, catalogued objects, the arm with its tool.

Every builder takes the client it builds in (``BulletClient``), never a global one, so the
simulator, its render worker and the planner's collision world each build the same geometry in
clients of their own.
"""

from __future__ import annotations

from dataclasses import dataclass

import pybullet

from cell_core.description import ArmDescription, BinPose, TableDescription, bin_box_shapes
from cell_core.robot_model import tool_link_names, write_arm_with_tool_urdf

BIN_RGBA = (0.35, 0.45, 0.55, 1.0)
TABLE_RGBA = (0.78, 0.74, 0.68, 1.0)


def create_table(client, table: TableDescription, with_collision: bool = True) -> int:
    """The table as a box whose top face is the world z = 0 plane."""
    half = (table.size_m[0] / 2, table.size_m[1] / 2, table.size_m[2] / 2)
    collision = (client.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
                 if with_collision else -1)
    visual = client.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=TABLE_RGBA)
    return client.createMultiBody(0.0, collision, visual, (*table.center_xy_m, -half[2]))


@dataclass
class ArmBodies:
    body_id: int
    joint_indices: list  # pybullet joint index per described joint
    tool_link_index: int


def link_index_by_name(client, body_id: int) -> dict:
    names = {}
    for index in range(client.getNumJoints(body_id)):
        info = client.getJointInfo(body_id, index)
        names[info[12].decode()] = index
        names.setdefault("joint:" + info[1].decode(), index)
    return names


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
    index = link_index_by_name(client, body)
    joint_indices = [index["joint:" + name] for name in arm.joint_names]
    for j, q in zip(joint_indices, arm.home_positions_rad, strict=True):
        client.resetJointState(body, j, q)
    return ArmBodies(body, joint_indices, index[tool_link_names(arm)["tool"]])
