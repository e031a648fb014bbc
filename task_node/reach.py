"""Where the arm can put its wrist: a quick test of a tool pose before the planner is asked.

An arm of the LBR iiwa's kind has a spherical shoulder (joints 1-3 meet at joint 2's origin), one
elbow joint (4) and a spherical wrist (joints 5-7 meet at joint 6's origin, on the tool's axis).
Whatever the redundant arm's posture, its wrist centre then lies between two spheres about the
shoulder: ``outer_m`` with the arm stretched (less a margin: stretched, the arm is singular and
the planner's IK steps jump there) and ``inner_m`` with the elbow folded to its joint limit.
For a tool pose the wrist centre is fixed: ``wrist_from_tool_m`` back along the tool's z axis.

A descend the planner refused as out of reach (or for a joint jump) had its wrist centre
outside that shell: on 200 random tilted faces over the source bin, the 174 lines the planner
planned had it 0.412-0.808 m from the shoulder at both waypoints; of its 21 refusals for IK or
a jump, each had one waypoint below 0.41 m (tilted toward the base near it: joint 4 folded to
its limit) or above 0.81 m (tilted away on the far side). The task uses this to put such a
pick off (``BinTransferProgram._choose``); the planner keeps the last word.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cell_core.errors import CellError
from cell_core.kinematics import ArmKinematics

STRETCH_MARGIN_M = 0.01  # the stretched arm's singularity: IK jumps within this of full reach
# Configurations the arm's shape is checked at (rad): lengths and the wrist on the tool axis
# must hold at each for the test to apply.
CHECK_SEED = 0
CHECK_CONFIGURATIONS = 8
SHAPE_TOLERANCE_M = 1e-6
# Chain point indices (ArmKinematics.chain_points_world: base, joints 1-7, tool point).
SHOULDER, ELBOW, WRIST = 2, 4, 6
ELBOW_JOINT = 3  # joint 4's index among the joints


class ReachShapeError(CellError):
    """The arm is not of the kind this test describes (no spherical shoulder or wrist)."""


@dataclass(frozen=True)
class WristReach:
    shoulder_world: np.ndarray  # (3,) [m]
    wrist_from_tool_m: float  # the wrist centre this far behind the tool point, along tool z
    inner_m: float  # nearest the wrist centre comes to the shoulder (elbow at its limit)
    outer_m: float  # farthest it goes (stretched, less STRETCH_MARGIN_M)

    @classmethod
    def of(cls, kinematics: ArmKinematics, lower_rad, upper_rad) -> WristReach:
        """From the arm's kinematics and joint limits. Raises ``ReachShapeError`` where the
        arm is not of this kind (its lengths change with the posture, or the wrist centre is
        off the tool's axis)."""
        lower, upper = np.asarray(lower_rad, dtype=float), np.asarray(upper_rad, dtype=float)
        rng = np.random.default_rng(CHECK_SEED)
        shapes = []
        for _ in range(CHECK_CONFIGURATIONS):
            q = rng.uniform(lower, upper)
            points = kinematics.chain_points_world(q)
            tool = kinematics.tool_pose_world(q)
            upper_arm = np.linalg.norm(points[ELBOW] - points[SHOULDER])
            forearm = np.linalg.norm(points[WRIST] - points[ELBOW])
            behind = tool[:3, 3] - points[WRIST]  # tool point from the wrist centre
            along = float(behind @ tool[:3, 2])
            off_axis = float(np.linalg.norm(behind - along * tool[:3, 2]))
            if off_axis > SHAPE_TOLERANCE_M:
                raise ReachShapeError(f"the wrist centre is {1000 * off_axis:.1f} mm off the "
                                      "tool's axis: no spherical wrist on it")
            shapes.append((upper_arm, forearm, along, points[SHOULDER]))
        first = np.array(shapes[0][:3])
        for upper_arm, forearm, along, shoulder in shapes[1:]:
            if np.max(np.abs(np.array([upper_arm, forearm, along]) - first)) > \
                    SHAPE_TOLERANCE_M or np.linalg.norm(shoulder - shapes[0][3]) > \
                    SHAPE_TOLERANCE_M:
                raise ReachShapeError("the arm's shoulder-elbow-wrist lengths change with "
                                      "its posture: not a spherical shoulder and wrist")
        upper_arm, forearm, along = (float(v) for v in first)
        fold_rad = float(max(abs(lower[ELBOW_JOINT]), abs(upper[ELBOW_JOINT])))
        # The elbow's interior angle is pi minus joint 4's angle (no offsets at the elbow).
        inner = np.sqrt(upper_arm**2 + forearm**2
                        - 2.0 * upper_arm * forearm * np.cos(np.pi - fold_rad))
        return cls(np.array(shapes[0][3], dtype=float), along, float(inner),
                   upper_arm + forearm - STRETCH_MARGIN_M)

    def wrist_world(self, tool_pose_world: np.ndarray) -> np.ndarray:
        tool = np.asarray(tool_pose_world, dtype=float)
        return tool[:3, 3] - self.wrist_from_tool_m * tool[:3, 2]

    def beyond_m(self, tool_pose_world: np.ndarray) -> float:
        """How far the wrist centre for ``tool_pose_world`` lies outside the shell [m]:
        positive inside the inner sphere or outside the outer one, 0 or less within it."""
        distance_m = float(np.linalg.norm(self.wrist_world(tool_pose_world)
                                          - self.shoulder_world))
        return max(self.inner_m - distance_m, distance_m - self.outer_m)
