"""How near the tool comes to the source bin's walls along a pick's approach, before the planner
is asked for it.

The planner refuses a descend whose cup or extrusion comes within its Cartesian padding (3 mm)
of the bin (``planner_node.planner``, ``cartesian_padding_m``); such a refusal is a failed
attempt, and the largest class of them in the 1000-pick soaks at 90fc2bf and 613a578 (12 of 30,
the 18 mm extrusion over a lip 20-25 mm from a wall). The tool's collision shapes are
cylinders on its axis (``cell_core.robot_model.tool_collision_cylinders``, as the planner's URDF
builds them) and the bin is five boxes (``cell_core.description.bin_box_shapes``, as the
planner's collision world builds them from the same bin pose), so the clearance the planner
will find between them is known here: points on the cylinders' surfaces, at poses along the
approach (from its start, ``approach_m`` back along the cup's axis, to the pressed contact,
the orientation unchanged), each against each box. ``test/task/test_wall_clearance.py``
checks it against the planner's own collision world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cell_core.description import BinPose, bin_box_shapes

RING_POINTS = 32  # points around each ring of a cylinder's surface
RING_SPACING_M = 0.002  # between the rings along a cylinder, and across its end discs [m]
APPROACH_STEP_M = 0.005  # between the poses checked along the approach [m]
# Parts of the tool higher than this above the walls' top are not measured: the clearance is
# asked about within a few mm (farther than this it is reported as infinite) [m]
NEAR_ABOVE_TOP_M = 0.05
# PyBullet builds a URDF cylinder as a convex hull with a collision margin: the planner's
# distances from the tool to the bin were 0.6-1.0 mm less than the exact cylinder's at 102
# poses by the walls (measured once against the planner's world; the test keeps the two
# within 0.5 mm), so the tool counts this much larger [m]
PLANNER_SHAPE_MARGIN_M = 0.001


@dataclass(frozen=True)
class ToolWallClearance:
    """The tool's surface as points in its own frame (z out of the cup, origin at the lip),
    and the bin's wall and floor thicknesses."""

    points_tool: np.ndarray  # (N, 3) [m]
    wall_thickness_m: float
    floor_thickness_m: float

    @classmethod
    def of(cls, cylinders, wall_thickness_m: float, floor_thickness_m: float
           ) -> ToolWallClearance:
        """From the tool's cylinders, (radius, nearest, farthest) back from the lip [m]."""
        if not cylinders:
            raise ValueError("the tool has no collision cylinders to check against the walls")
        angles = np.linspace(0.0, 2 * np.pi, RING_POINTS, endpoint=False)
        circle = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        points = []
        for radius_m, near_m, far_m in cylinders:
            if not (radius_m > 0.0 and near_m < far_m):
                raise ValueError(f"a tool cylinder of radius {radius_m} m from {near_m} to "
                                 f"{far_m} m behind the lip is not a cylinder")
            rings = max(2, int(np.ceil((far_m - near_m) / RING_SPACING_M)) + 1)
            for back_m in np.linspace(near_m, far_m, rings):
                points.append(np.column_stack([radius_m * circle,
                                               np.full(RING_POINTS, -back_m)]))
            discs = max(1, int(np.ceil(radius_m / RING_SPACING_M)))
            for back_m in (near_m, far_m):  # the end discs, inside their rims
                for r_m in np.linspace(0.0, radius_m, discs, endpoint=False):
                    points.append(np.column_stack([r_m * circle,
                                                   np.full(RING_POINTS, -back_m)]))
        return cls(np.concatenate(points), float(wall_thickness_m), float(floor_thickness_m))

    def at_pose_m(self, tool_pose_world: np.ndarray, bin_pose: BinPose) -> float:
        """The least distance from the tool at ``tool_pose_world`` to the bin's walls and floor,
        as the planner measures it [m]; negative: inside one (at most half a wall deep);
        infinite where the whole tool is more than NEAR_ABOVE_TOP_M above the walls' top."""
        return self._least_m([np.asarray(tool_pose_world, dtype=float)], bin_pose)

    def along_approach_m(self, pre_world: np.ndarray, contact_world: np.ndarray,
                         bin_pose: BinPose) -> float:
        """The least distance over the straight approach from ``pre_world`` to
        ``contact_world`` (the same orientation; poses APPROACH_STEP_M apart) [m]."""
        pre, contact = np.asarray(pre_world, dtype=float), np.asarray(contact_world, dtype=float)
        length_m = float(np.linalg.norm(contact[:3, 3] - pre[:3, 3]))
        poses = []
        for fraction in np.linspace(0.0, 1.0, max(2, int(np.ceil(length_m / APPROACH_STEP_M))
                                                   + 1)):
            pose = contact.copy()
            pose[:3, 3] = pre[:3, 3] + fraction * (contact[:3, 3] - pre[:3, 3])
            poses.append(pose)
        return self._least_m(poses, bin_pose)

    def _least_m(self, poses_world, bin_pose: BinPose) -> float:
        bin_world = bin_pose.matrix
        # every pose's points, in the bin's frame
        points_bin = np.concatenate([
            (self.points_tool @ pose[:3, :3].T + pose[:3, 3] - bin_world[:3, 3])
            @ bin_world[:3, :3] for pose in poses_world])
        # Only what is below the walls' top (and the least distance asked about above it) can
        # come near them: most of the extrusion, where the lip is below the rim, is not.
        top_m = self.floor_thickness_m + bin_pose.inner_size_m[2] + NEAR_ABOVE_TOP_M
        points_bin = points_bin[points_bin[:, 2] <= top_m]
        if not len(points_bin):
            return np.inf
        least = np.inf
        for half, centre in bin_box_shapes(bin_pose, self.wall_thickness_m,
                                           self.floor_thickness_m):
            beyond = np.abs(points_bin - np.asarray(centre)) - np.asarray(half)
            outside = np.linalg.norm(np.maximum(beyond, 0.0), axis=1)
            inside = np.minimum(beyond.max(axis=1), 0.0)
            least = min(least, float(np.min(outside + inside)))
        return least - PLANNER_SHAPE_MARGIN_M
