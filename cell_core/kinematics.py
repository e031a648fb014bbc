"""Forward kinematics and the geometric Jacobian of an arm's serial chain, from its URDF.

Pure numpy: the chain from the arm's base link to its tool frame is read from the same URDF the
simulator loads (the arm plus the generated tool links), so the planner, the task node and
evaluation compute the tool pose exactly as the simulated robot has it.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass

import numpy as np

from cell_core.description import ArmDescription
from cell_core.errors import CellDescriptionError
from cell_core.poses import matrix_from_xyz_rpy
from cell_core.robot_model import arm_with_tool_urdf


@dataclass(frozen=True)
class ChainJoint:
    name: str
    origin: np.ndarray  # T_parent_joint at q = 0
    axis: np.ndarray  # unit axis in the joint frame; zeros for a fixed joint
    movable: bool


def _floats(text: str | None, default: tuple) -> tuple:
    return tuple(float(v) for v in text.split()) if text else default


def chain_joints(urdf_text: str, base_link: str, tip_link: str) -> list[ChainJoint]:
    """Joints from ``base_link`` to ``tip_link`` in order (URDF tree walk from the tip up)."""
    root = ElementTree.fromstring(urdf_text)
    by_child = {j.find("child").get("link"): j for j in root.iter("joint")}
    chain = []
    link = tip_link
    while link != base_link:
        joint = by_child.get(link)
        if joint is None:
            raise CellDescriptionError("<urdf>", f"link {link}", "<no parent joint>",
                                       f"a chain from {base_link} to {tip_link}")
        origin = joint.find("origin")
        xyz = _floats(origin.get("xyz") if origin is not None else None, (0.0, 0.0, 0.0))
        rpy = _floats(origin.get("rpy") if origin is not None else None, (0.0, 0.0, 0.0))
        joint_type = joint.get("type")
        axis_element = joint.find("axis")
        axis = np.array(_floats(axis_element.get("xyz") if axis_element is not None else None,
                                (1.0, 0.0, 0.0)))
        movable = joint_type in ("revolute", "continuous")
        if joint_type not in ("revolute", "continuous", "fixed"):
            raise CellDescriptionError("<urdf>", f"joint {joint.get('name')}", joint_type,
                                       "revolute, continuous or fixed joints in the arm chain")
        chain.append(ChainJoint(
            name=joint.get("name"),
            origin=matrix_from_xyz_rpy(xyz, rpy),
            axis=axis / np.linalg.norm(axis) if movable else np.zeros(3),
            movable=movable,
        ))
        link = joint.find("parent").get("link")
    return chain[::-1]


_EYE3 = np.eye(3)


def _skew(axis: np.ndarray) -> np.ndarray:
    x, y, z = axis
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _axis_rotation(skew: np.ndarray, skew_squared: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues' formula for a unit axis given by its skew matrix and that matrix squared
    (made once per joint: FK runs in the planner's innermost loops, where scipy's Rotation cost
    ~20x more per call and building these each time a third of FK)."""
    return _EYE3 + math.sin(angle_rad) * skew + (1.0 - math.cos(angle_rad)) * skew_squared


class ArmKinematics:
    """FK and Jacobian of one arm, base pose included: results are in the world frame."""

    def __init__(self, arm: ArmDescription, urdf_text: str | None = None):
        self.arm = arm
        urdf_text = urdf_text or arm_with_tool_urdf(arm)
        self._chain = chain_joints(urdf_text, arm.base_link, arm.tool_frame)
        movable = [j.name for j in self._chain if j.movable]
        if movable != list(arm.joint_names):
            raise CellDescriptionError(arm.urdf_path, "joint_names", list(arm.joint_names),
                                       f"the chain's movable joints in order: {movable}")
        self._base_pose_world = arm.base_pose.matrix
        # Fold fixed joints into the next movable joint's origin: one product per joint.
        self._segments = []
        offset = np.eye(4)
        for joint in self._chain:
            offset = offset @ joint.origin
            if joint.movable:
                self._segments.append((offset, joint.axis))
                offset = np.eye(4)
        self._tip_offset = offset
        self._axes = np.array([axis for _, axis in self._segments])
        self._rodrigues = [(_skew(axis), _skew(axis) @ _skew(axis)) for axis in self._axes]

    @property
    def dof(self) -> int:
        return self.arm.dof

    def _frames(self, positions_rad: np.ndarray):
        """World pose of each movable joint's frame, and the tool pose."""
        pose = self._base_pose_world
        joint_frames = []
        for (offset, _), (skew, skew_squared), angle in zip(
                self._segments, self._rodrigues, positions_rad, strict=True):
            pose = pose @ offset
            joint_frames.append(pose)
            rotated = pose.copy()
            rotated[:3, :3] = pose[:3, :3] @ _axis_rotation(skew, skew_squared, float(angle))
            pose = rotated
        return joint_frames, pose @ self._tip_offset

    def chain_points_world(self, positions_rad) -> np.ndarray:
        """(dof + 2, 3): the base, each movable joint's origin and the tool point [m, world]."""
        joint_frames, tool = self._frames(np.asarray(positions_rad, dtype=float))
        return np.array([self._base_pose_world[:3, 3], *(f[:3, 3] for f in joint_frames),
                         tool[:3, 3]])

    def tool_pose_world(self, positions_rad) -> np.ndarray:
        """T_world_tool (4, 4) at the joint positions [rad]."""
        return self._frames(np.asarray(positions_rad, dtype=float))[1]

    def jacobian_world(self, positions_rad) -> tuple[np.ndarray, np.ndarray]:
        """(6, dof) geometric Jacobian of the tool frame origin in world axes (linear rows
        first, then angular), and T_world_tool."""
        joint_frames, tool = self._frames(np.asarray(positions_rad, dtype=float))
        frames = np.array(joint_frames)
        axes_world = np.einsum("nij,nj->ni", frames[:, :3, :3], self._axes)
        jacobian = np.empty((6, len(joint_frames)))
        jacobian[:3] = np.cross(axes_world, tool[:3, 3] - frames[:, :3, 3]).T
        jacobian[3:] = axes_world.T
        return jacobian, tool
