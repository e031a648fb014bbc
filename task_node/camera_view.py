"""Whether the arm, or what it holds, stands in a fixed camera's view of the bin it looks at.

A look at a bin is only worth asking for when nothing of the arm is between the camera and what
perception takes for the bin's contents, nor among them: perception segments what it sees
there, and an arm or a held object is seen as one more object (picked; the cup finds nothing),
or hides what lies under it. The task decides when to ask from geometry alone, never from the
images:

- the volume that matters is the hull of the camera's centre and of the box perception keeps
  as the bin's (perception_node/segmentation.py ``inside_bin``: up to 0.3 m over the rim, and
  out over the walls): every ray from the camera into that box runs inside it;
- the arm is spheres along the lines between its joint origins (its kinematic chain), a held
  object spheres over the box it fills below the cup;
- a sphere is in view when it reaches into that hull (tested against the hull's faces: near an
  edge this may call a sphere in view that is not, never the other way).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from cell_core.description import BinPose, CameraDescription

# An iiwa 14's links are 0.12-0.16 m across, wider at the joints: a sphere of this radius on the
# line between two joint origins covers the link around it, with a few cm to spare.
ARM_RADIUS_M = 0.10
TOOL_MARGIN_M = 0.012  # around the end effector's own radius [m]
SPACING_M = 0.04  # between the spheres along a link [m]: under half their radius
HELD_SPACING_M = 0.05  # between the spheres over a held box [m]
# What perception takes for the bin's contents (perception_node/segmentation.py inside_bin):
# up to 0.3 m above the rim, and up to 6 cm out over the walls.
ABOVE_RIM_M = 0.30
OUTSIDE_WALLS_M = 0.06


@dataclass(frozen=True)
class BinView:
    """One camera's view of one bin: the hull of the camera's centre and the bin's box."""

    camera_name: str
    bin_name: str
    faces: np.ndarray  # (M, 4) outward unit normal n and offset d: inside where n.x + d <= 0
    box_corners_world: np.ndarray  # (8, 3) the bin's box, as perception keeps it

    @classmethod
    def of(cls, camera: CameraDescription, bin_name: str, pose: BinPose, floor_z_m: float,
           rim_z_m: float, above_rim_m: float = ABOVE_RIM_M,
           outside_walls_m: float = OUTSIDE_WALLS_M) -> BinView:
        """The bin at ``pose`` as ``camera`` sees it: its box from the floor to
        ``above_rim_m`` over the rim, ``outside_walls_m`` wider than its inside."""
        length = pose.inner_size_m[0] / 2 + outside_walls_m
        width = pose.inner_size_m[1] / 2 + outside_walls_m
        corners_bin = np.array([(x, y, z) for z in (floor_z_m, rim_z_m + above_rim_m)
                                for x in (-length, length) for y in (-width, width)])
        corners = corners_bin @ pose.matrix[:3, :3].T + pose.matrix[:3, 3]
        camera_world = camera.extrinsics.matrix
        optical_z = (corners - camera_world[:3, 3]) @ camera_world[:3, 2]
        if np.any(optical_z <= 0.0):
            raise ValueError(f"the {bin_name} bin is partly behind {camera.name}: no view of it")
        hull = ConvexHull(np.vstack([camera_world[:3, 3], corners]))
        return cls(camera.name, bin_name, hull.equations, corners)

    def spheres_in_view(self, centers_world: np.ndarray, radii_m) -> bool:
        """Any of the spheres reaches into the view (the largest of its face distances is a
        lower bound of its distance to the hull)."""
        centers = np.asarray(centers_world, dtype=float).reshape(-1, 3)
        distance = np.max(centers @ self.faces[:, :3].T + self.faces[:, 3], axis=1)
        return bool(np.any(distance <= np.asarray(radii_m, dtype=float)))

    def held_in_view(self, tool_pose_world: np.ndarray, box_m) -> bool:
        """The box a held object fills reaches into the view: ``box_m`` (x, y, z) in tool
        axes, centred on the cup's axis, from the lip down to z (tool z points into it)."""
        centers, radius = held_box_spheres(tool_pose_world, box_m)
        return self.spheres_in_view(centers, radius)


def arm_spheres(chain_points_world: np.ndarray, tool_length_m: float = 0.0,
                tool_radius_m: float = 0.0, radius_m: float = ARM_RADIUS_M,
                spacing_m: float = SPACING_M) -> tuple[np.ndarray, np.ndarray]:
    """Sphere centres along the chain (base, joint origins, tool point), no further apart than
    ``spacing_m``, and their radii: ``radius_m``, and ``tool_radius_m`` over the last
    ``tool_length_m`` before the tool point (the end effector, thinner than the arm)."""
    points = np.asarray(chain_points_world, dtype=float)
    centers = [points[0]]
    for start, end in zip(points[:-1], points[1:], strict=True):
        count = int(np.ceil(np.linalg.norm(end - start) / spacing_m))
        for fraction in np.arange(1, count + 1) / max(count, 1):
            centers.append(start + fraction * (end - start))
    centers = np.array(centers)
    radii = np.full(len(centers), radius_m)
    if tool_length_m > 0.0:
        # The spheres on the end effector (from the tool point back to the flange); the
        # flange's sphere and those before it keep the arm's radius.
        from_tool = np.linalg.norm(centers - points[-1], axis=1)
        radii[from_tool < tool_length_m] = tool_radius_m
    return centers, radii


def held_box_spheres(tool_pose_world: np.ndarray, box_m,
                     spacing_m: float = HELD_SPACING_M) -> tuple[np.ndarray, float]:
    """Sphere centres on a grid through the held box, and the radius that covers it."""
    x, y, z = (float(v) for v in box_m)
    axes = [np.linspace(-x / 2, x / 2, max(2, int(np.ceil(x / spacing_m)) + 1)),
            np.linspace(-y / 2, y / 2, max(2, int(np.ceil(y / spacing_m)) + 1)),
            np.linspace(0.0, z, max(2, int(np.ceil(z / spacing_m)) + 1))]
    steps = [a[1] - a[0] for a in axes]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    centers = grid @ tool_pose_world[:3, :3].T + tool_pose_world[:3, 3]
    return centers, 0.5 * float(np.linalg.norm(steps))


def clear_from_s(times_s, in_view) -> float | None:
    """The first of ``times_s`` from which every sample is out of view (``in_view`` False);
    None when the last one is in view."""
    clear_s = None
    for time_s, seen in zip(times_s, in_view, strict=True):
        if seen:
            clear_s = None
        elif clear_s is None:
            clear_s = float(time_s)
    return clear_s
