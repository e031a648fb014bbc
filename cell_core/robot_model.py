"""The arm's URDF with the end effector attached, built from the cell description.

Both the simulator and the planner load the URDF this module writes, so they share one model:
the arm URDF named in the description plus the tool links generated from the end-effector
entry. ``read_urdf_joints`` reads joint names and limits without a simulator, for the
robot-description check that runs before any simulation test.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass

from cell_core.description import ArmDescription
from cell_core.errors import CellDescriptionError


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    joint_type: str
    parent: str
    child: str
    lower_rad: float | None
    upper_rad: float | None
    velocity_rad_s: float | None


def read_urdf_joints(urdf_path: str) -> list[UrdfJoint]:
    """All joints of a URDF, in file order."""
    try:
        root = ElementTree.parse(urdf_path).getroot()
    except (OSError, ElementTree.ParseError) as error:
        raise CellDescriptionError(urdf_path, "<urdf>", str(error), "a readable URDF") from error
    joints = []
    for joint in root.iter("joint"):
        limit = joint.find("limit")

        def attribute(name, limit=limit):
            return float(limit.get(name)) if limit is not None and limit.get(name) else None

        joints.append(UrdfJoint(
            name=joint.get("name"),
            joint_type=joint.get("type"),
            parent=joint.find("parent").get("link"),
            child=joint.find("child").get("link"),
            lower_rad=attribute("lower"),
            upper_rad=attribute("upper"),
            velocity_rad_s=attribute("velocity"),
        ))
    return joints


def joint_position_limits(arm: ArmDescription) -> tuple[tuple[float, float], ...]:
    """(lower, upper) [rad] of each arm joint, from the URDF, in the description's order."""
    by_name = {j.name: j for j in read_urdf_joints(arm.urdf_path)}
    limits = []
    for name in arm.joint_names:
        joint = by_name.get(name)
        if joint is None or joint.lower_rad is None or joint.upper_rad is None:
            raise CellDescriptionError(arm.urdf_path, f"joint {name}", "<missing or no limits>",
                                       "a revolute joint with lower and upper limits")
        limits.append((joint.lower_rad, joint.upper_rad))
    return tuple(limits)


def _cylinder_link(name: str, radius_m: float, length_m: float, mass_kg: float,
                   rgba: str, collision_length_m: float | None = None) -> str:
    collision_length_m = length_m if collision_length_m is None else collision_length_m
    inertia = mass_kg * (3 * radius_m**2 + length_m**2) / 12.0
    return f"""
  <link name="{name}">
    <inertial>
      <origin xyz="0 0 {length_m / 2:.6f}"/>
      <mass value="{mass_kg}"/>
      <inertia ixx="{inertia:.8f}" ixy="0" ixz="0" iyy="{inertia:.8f}" iyz="0"
               izz="{mass_kg * radius_m**2 / 2:.8f}"/>
    </inertial>
    <visual>
      <origin xyz="0 0 {length_m / 2:.6f}"/>
      <geometry><cylinder radius="{radius_m}" length="{length_m}"/></geometry>
      <material name="{name}_material"><color rgba="{rgba}"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 {collision_length_m / 2:.6f}"/>
      <geometry><cylinder radius="{radius_m}" length="{collision_length_m}"/></geometry>
    </collision>
  </link>"""


def _fixed_joint(name: str, parent: str, child: str, xyz, rpy) -> str:
    return f"""
  <joint name="{name}" type="fixed">
    <parent link="{parent}"/>
    <child link="{child}"/>
    <origin xyz="{' '.join(f'{v:.6f}' for v in xyz)}" rpy="{' '.join(f'{v:.6f}' for v in rpy)}"/>
  </joint>"""


# The end effector's links are named <arm>_tool_extrusion and <arm>_suction_cup: a planner's
# collision reason that names one of them is the tool's own shape in the way.
EXTRUSION_LINK_SUFFIX = "_tool_extrusion"
CUP_LINK_SUFFIX = "_suction_cup"


def rigid_cup_length_m(tool) -> float:
    """The cup's rigid collision length from its top: it ends ``compliance_m`` above the lip,
    where the bellows gives way [m]."""
    return max(tool.cup_height_m - tool.compliance_m, 0.002)


def tool_collision_cylinders(tool) -> tuple[tuple[float, float, float], ...]:
    """The tool's collision shapes as the URDF below builds them: (radius, nearest, farthest)
    per cylinder on the tool's axis, the distances back from the cup's lip (the tool frame,
    z out of the cup) [m]: the rigid part of the cup, then the extrusion up to the flange."""
    return ((tool.cup_radius_m, tool.cup_height_m - rigid_cup_length_m(tool), tool.cup_height_m),
            (tool.extrusion_radius_m, tool.cup_height_m, tool.flange_to_tool_m))


def tool_link_names(arm: ArmDescription) -> dict[str, str]:
    return {
        "extrusion": f"{arm.name}{EXTRUSION_LINK_SUFFIX}",
        "cup": f"{arm.name}{CUP_LINK_SUFFIX}",
        "tool": arm.tool_frame,
    }


def arm_with_tool_urdf(arm: ArmDescription) -> str:
    """URDF text of the arm with its end effector; mesh paths made absolute."""
    tool = arm.end_effector
    names = tool_link_names(arm)
    with open(arm.urdf_path, encoding="utf-8") as stream:
        text = stream.read()
    mesh_dir = os.path.dirname(os.path.abspath(arm.urdf_path))
    text = text.replace('filename="meshes/', f'filename="{mesh_dir}/meshes/')
    rigid_cup_m = rigid_cup_length_m(tool)
    tool_xml = "".join([
        _fixed_joint(f"{arm.name}_tool_mount_joint", arm.flange_link, names["extrusion"],
                     arm.tool_mount.translation_m, arm.tool_mount.rotation_rpy_rad),
        _cylinder_link(names["extrusion"], tool.extrusion_radius_m, tool.extrusion_length_m,
                       0.3, "0.7 0.7 0.7 1"),
        _fixed_joint(f"{arm.name}_suction_cup_joint", names["extrusion"], names["cup"],
                     (0, 0, tool.extrusion_length_m), (0, 0, 0)),
        _cylinder_link(names["cup"], tool.cup_radius_m, tool.cup_height_m, 0.05,
                       "0.1 0.1 0.1 1", collision_length_m=rigid_cup_m),
        _fixed_joint(f"{arm.name}_tool_joint", names["cup"], names["tool"],
                     (0, 0, tool.cup_height_m), (0, 0, 0)),
        f"""
  <link name="{names['tool']}">
    <inertial><mass value="0.001"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
  </link>
""",
    ])
    closing = text.rfind("</robot>")
    if closing < 0:
        raise CellDescriptionError(arm.urdf_path, "<urdf>", "no </robot>", "a URDF robot")
    return text[:closing] + tool_xml + text[closing:]


def write_arm_with_tool_urdf(arm: ArmDescription, directory: str | None = None) -> str:
    """Write the combined URDF to a content-addressed file and return its path."""
    text = arm_with_tool_urdf(arm)
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    directory = directory or os.path.join(tempfile.gettempdir(), "pick_place_cell_models")
    os.makedirs(directory, exist_ok=True)
    path = os.path.join(directory, f"{arm.name}_with_tool_{digest}.urdf")
    if not os.path.exists(path):
        partial = f"{path}.{os.getpid()}.tmp"
        with open(partial, "w", encoding="utf-8") as stream:
            stream.write(text)
        os.replace(partial, path)
    return path
