"""Foxglove scene primitives from the cell's messages (no rclpy here: plain values in).

The live view (cell_launcher/live_view.py) draws, in the ``world`` frame: the bins and objects
as perception publishes them (visualization_msgs markers: cubes, cylinders, arrows, spheres),
the robot as a line through its joint origins (forward kinematics of the latest joint state),
and tool paths (planned: FK of the planner's trajectory; executed: FK of joint states).
"""

from __future__ import annotations

import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

WORLD_FRAME = "world"
# visualization_msgs/Marker type constants
MARKER_ARROW, MARKER_CUBE, MARKER_SPHERE, MARKER_CYLINDER = 0, 1, 2, 3


def timestamp(time_s: float) -> Timestamp:
    sec = int(np.floor(time_s))
    return Timestamp(sec=sec, nsec=int(round((time_s - sec) * 1e9)) % 1_000_000_000)


def pose(position, quaternion_xyzw=(0.0, 0.0, 0.0, 1.0)) -> Pose:
    x, y, z = (float(v) for v in position)
    qx, qy, qz, qw = (float(v) for v in quaternion_xyzw)
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def color(rgba) -> Color:
    r, g, b, a = (float(v) for v in rgba)
    return Color(r=r, g=g, b=b, a=a)


def marker_entity(entity_id: str, marker_type: int, position, quaternion_xyzw, scale, rgba,
                  time_s: float, frame_id: str = WORLD_FRAME) -> SceneEntity | None:
    """One visualization marker as a scene entity; None for a type we do not draw."""
    at, tint = pose(position, quaternion_xyzw), color(rgba)
    size = Vector3(x=float(scale[0]), y=float(scale[1]), z=float(scale[2]))
    primitives: dict = {}
    if marker_type == MARKER_CUBE:
        primitives["cubes"] = [CubePrimitive(pose=at, size=size, color=tint)]
    elif marker_type == MARKER_CYLINDER:
        primitives["cylinders"] = [CylinderPrimitive(pose=at, size=size, bottom_scale=1.0,
                                                     top_scale=1.0, color=tint)]
    elif marker_type == MARKER_SPHERE:
        primitives["spheres"] = [SpherePrimitive(pose=at, size=size, color=tint)]
    elif marker_type == MARKER_ARROW:  # Marker: x length, y shaft, z head diameter
        length = float(scale[0])
        primitives["arrows"] = [ArrowPrimitive(
            pose=at, shaft_length=0.75 * length, shaft_diameter=float(scale[1]),
            head_length=0.25 * length, head_diameter=float(scale[2]), color=tint)]
    else:
        return None
    return SceneEntity(timestamp=timestamp(time_s), frame_id=frame_id, id=entity_id,
                       frame_locked=False, **primitives)


def line_entity(entity_id: str, points_m: np.ndarray, rgba, thickness_px: float,
                time_s: float) -> SceneEntity:
    """A polyline through ``points_m`` (N, 3) [m, world], thickness in screen pixels."""
    line = LinePrimitive(
        type=LinePrimitiveLineType.LineStrip, pose=pose((0.0, 0.0, 0.0)),
        thickness=float(thickness_px), scale_invariant=True,
        points=[Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in points_m],
        color=color(rgba))
    return SceneEntity(timestamp=timestamp(time_s), frame_id=WORLD_FRAME, id=entity_id,
                       frame_locked=False, lines=[line])
