"""One detection: bin poses, faces, fitted objects and ordered picks from one RGB-D frame pair.

No rclpy. ``detect_bin_contents`` runs the pipeline on the source camera's frame; candidates are
ordered as the warehouse pipeline does (highest mean face z first), with reachability (inside the
arm's top-down reach annulus, cup and extrusion clear of the bin walls, face turned up enough)
and the spade projects' neighbour count (fewer neighbours first) as tie-breaks.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import cv2
import numpy as np

from cell_core.camera_geometry import project
from cell_core.description import CellDescription
from cell_core.errors import CellError
from cell_core.height_grid import HeightGrid
from cell_core.poses import invert, transform_points
from perception_node.bin_detection import BinEstimate, BinNotFound, detect_bin
from perception_node.cylinder_fit import fit_lying_cylinder, top_line_tool_pose
from perception_node.height_map import height_grid
from perception_node.model_fit import CameraView, FitSettings, ObjectFit, fit_face
from perception_node.pick_point import Pick, pick_on_face, side_pick
from perception_node.point_cloud import filtered_depth_m, world_points
from perception_node.segmentation import (
    SegmentationSettings,
    inside_bin,
    segment_regions,
    split_at_necks,
)

MAX_FACE_TILT_DEG = 45.0  # the cup seals within 15 deg; the arm tilts the rest (planner decides)
Z_TIE_M = 0.01  # faces within this height count as equally high
NEIGHBOUR_RADIUS_M = 0.08
ABOVE_RIM_MARGIN_M = 0.01  # a face a cup radius and this much above the rim is clear of walls
# Below the rim, a lip centre nearer a wall than the cup radius plus these is refused: upright
# for a lying cylinder, leaning away from the wall (the task's wall_tilt_deg) for a face. An
# upright tool's 18 mm extrusion needs 22 mm [m].
UPRIGHT_WALL_SPARE_M = 0.005
LEANING_WALL_SPARE_M = 0.0045
MAX_WALL_SHIFT_M = 0.004  # a pick moves at most this far off a wall along its face [m]
LIP_OVERHANG_M = 0.0005  # ... and the lip over the model face's edge at most this [m]
DEFAULT_SEGMENTATION = SegmentationSettings()
DEFAULT_FITTING = FitSettings()
NEAR_BIN = SegmentationSettings(wall_margin_m=-0.03, floor_margin_m=-0.03)
ABOVE_FLOOR = SegmentationSettings(wall_margin_m=0.01, floor_margin_m=0.015)
MAX_OVERLAP = 0.25  # share of one fit's volume inside another beyond which they are one object
EXPLAINED_M = 0.004  # a face point this close to a fit's surface is explained by it
EXPLAINS_MORE = 1.15  # a later fit replaces an overlapping one only when clearly better
SIZE_ERROR_MARGIN_M = 0.002
EMPTY_BIN_PX = 60  # fewer pixels than this above the floor: nothing in the bin


class BadFrame(CellError):
    pass


@dataclass
class Detection:
    bins: dict[str, BinEstimate]
    objects: list[ObjectFit] = field(default_factory=list)
    picks: list[Pick] = field(default_factory=list)  # best first
    rejected: list[str] = field(default_factory=list)  # why faces were not picked
    faces: int = 0
    occupied_px: int = 0  # bin pixels clearly above the floor: 0 means the bin looks empty
    invalid_px: int = 0  # bin pixels without valid depth
    heights: HeightGrid | None = None  # how high the contents stand, per cell
    bin_measured: bool = True  # False: the rim was hidden, the last measured bin was used

    @property
    def empty(self) -> bool:
        return self.occupied_px < EMPTY_BIN_PX


def check_frame(rgb: np.ndarray, depth_m: np.ndarray, width: int, height: int) -> None:
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise BadFrame(f"color image has shape {rgb.shape}, not (H, W, 3)")
    if rgb.shape[:2] != depth_m.shape[:2]:
        raise BadFrame(f"color {rgb.shape[1]}x{rgb.shape[0]} and depth "
                       f"{depth_m.shape[1]}x{depth_m.shape[0]} sizes disagree")
    if (depth_m.shape[1], depth_m.shape[0]) != (width, height):
        raise BadFrame(f"image size {depth_m.shape[1]}x{depth_m.shape[0]} is not the "
                       f"camera_info's {width}x{height}")


def detect_bin_contents(cell: CellDescription, camera_name: str, rgb: np.ndarray,
                        depth_m: np.ndarray, camera_matrix: np.ndarray,
                        image_size_px: tuple[int, int] | None = None,
                        segmentation: SegmentationSettings = DEFAULT_SEGMENTATION,
                        fitting: FitSettings = DEFAULT_FITTING,
                        last_bin: BinEstimate | None = None) -> Detection:
    """One detection. ``last_bin``: this camera's last measured bin, used (and said so in
    ``bin_measured``) when the rim is hidden in this frame (an object lying on a wall, a pile
    above the rim): bins do not move between frames, their contents do."""
    camera = cell.cameras[camera_name]
    width, height = image_size_px or (camera.width_px, camera.height_px)
    check_frame(rgb, depth_m, width, height)
    camera_pose = camera.extrinsics.matrix
    raw_points = world_points(depth_m, camera_matrix, camera_pose)
    filtered = filtered_depth_m(depth_m)
    points = world_points(filtered, camera_matrix, camera_pose)
    view = CameraView(camera_matrix, camera_pose, filtered, depth_m)
    bin_name = camera.looks_at_bin
    description = cell.bins[bin_name]
    measured = True
    try:
        estimate = detect_bin(raw_points, description)
    except BinNotFound:
        if last_bin is None:
            raise
        estimate, measured = last_bin, False
    detection = Detection(bins={bin_name: estimate}, bin_measured=measured,
                          heights=height_grid(points, estimate.pose, description))
    faces, unexplained = segment_regions(points, rgb, estimate.pose, description, segmentation)
    detection.faces = len(faces)
    # The scene near the bin (its walls and floor included): what occludes and supports.
    near_bin = inside_bin(points, estimate.pose, description, NEAR_BIN)
    finite = np.all(np.isfinite(points), axis=-1)
    valid = points[near_bin & finite]
    detection.occupied_px = int(np.sum(inside_bin(points, estimate.pose, description,
                                                  ABOVE_FLOOR) & finite))
    rim_z_m = description.floor_thickness_m + estimate.pose.inner_size_m[2]
    detection.invalid_px = int(np.sum(_bin_footprint(camera_matrix, camera_pose, estimate,
                                                     rim_z_m, depth_m.shape) & ~finite))
    models = list(cell.objects.values())
    fitting = dataclasses.replace(fitting, floor_z_m=description.floor_thickness_m)
    cup_radius = cell.arm.end_effector.cup_radius_m
    for face in faces:
        fit = fit_face(face, models, valid, view, fitting)
        if fit is not None:
            detection.objects.append(fit)
            continue
        # No model fits it: it may be two faces side by side, of one height and colour.
        for part in split_at_necks(face, points, rgb, segmentation):
            fit = fit_face(part, models, valid, view, fitting)
            if fit is not None:
                detection.objects.append(fit)
    for region in unexplained:  # curved surfaces: a cylinder lying on its side
        fit = fit_lying_cylinder(region, points, rgb, models, view, fitting)
        if fit is not None:
            detection.objects.append(fit)
    detection.objects = unique_objects(detection.objects)
    for fit in detection.objects:
        reason = _unreachable(cell, estimate, fit, rim_z_m)
        if not reason and not fit.confident:
            reason = (f"pose not confirmed (support {fit.support:.2f}, seen through "
                      f"{fit.violation:.2f}{', ambiguous' if fit.ambiguous else ''})")
        if reason:
            detection.rejected.append(f"{fit.model.name}: {reason}")
            continue
        pick = side_pick(fit, top_line_tool_pose(fit)) if fit.lying_cylinder else \
            pick_on_face(fit, camera_pose[:3, 3], camera_matrix[0, 0], cup_radius)
        if pick is None:
            detection.rejected.append(f"{fit.model.name}: no flat spot as large as the cup")
            continue
        if not fit.lying_cylinder and not _above_rim(cell, fit, rim_z_m):
            near = pick
            pick = _off_the_walls(near, estimate, cup_radius)
            if pick is None:
                clearance = estimate.pose.wall_clearances_m(near.tool_pose_world[:3, 3]).min()
                detection.rejected.append(
                    f"{fit.model.name}: pick {1000 * clearance:.0f} mm from a wall")
                continue
        detection.picks.append(pick)
    detection.picks = _ordered(detection.picks, detection.objects)
    return detection


def _bin_footprint(camera_matrix, camera_pose, estimate: BinEstimate, rim_z_m: float,
                   shape) -> np.ndarray:
    """(H, W) bool: pixels inside the image of the bin's rim rectangle."""
    length, width, _ = estimate.pose.inner_size_m
    corners = np.array([[sx * length / 2, sy * width / 2, rim_z_m]
                        for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))])
    world = transform_points(estimate.pose.matrix, corners)
    optical = transform_points(invert(camera_pose), world)
    pixels = project(optical, camera_matrix).astype(np.int32)
    mask = np.zeros(shape, dtype=np.uint8)
    cv2.fillConvexPoly(mask, pixels, 1)
    return mask.astype(bool)


def volume_samples(model, pose: np.ndarray, count: int = 6) -> np.ndarray:
    """A grid of points filling the posed model (world frame)."""
    half = np.array(model.size_m) / 2
    axes = [np.linspace(-h, h, count + 2)[1:-1] for h in half]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    if model.shape == "cylinder":
        grid = grid[np.hypot(grid[:, 0], grid[:, 1]) <= model.radius_m]
    return grid @ pose[:3, :3].T + pose[:3, 3]


def signed_distance_m(model, pose: np.ndarray, points_world: np.ndarray) -> np.ndarray:
    """(N,) signed distance [m] of world points from the posed model's surface: negative
    inside, positive outside."""
    local = (points_world - pose[:3, 3]) @ pose[:3, :3]
    half = np.array(model.size_m) / 2
    if model.shape == "cylinder":
        q = np.stack([np.hypot(local[:, 0], local[:, 1]) - model.radius_m,
                      np.abs(local[:, 2]) - half[2]], axis=1)
    else:
        q = np.abs(local) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def contains(model, pose: np.ndarray, points_world: np.ndarray) -> np.ndarray:
    return signed_distance_m(model, pose, points_world) <= 0.0


def _explained(fit: ObjectFit, faces) -> int:
    """How many points of these faces lie on the fit's surface."""
    return sum(int(np.sum(np.abs(signed_distance_m(fit.model, fit.pose_world,
                                                   face.points_world)) < EXPLAINED_M))
               for face in faces)


def unique_objects(fits: list[ObjectFit]) -> list[ObjectFit]:
    """Solid objects do not overlap: of fits whose volumes overlap by more than a quarter
    (two faces of one object, seen as two), keep one: confirmed first, then the one whose
    surface explains more of both faces (a box seen on two faces: the wrong pose from one
    face leaves the other floating) or, explaining as much, the one that needs less of the
    object hidden (the smaller size error), then the larger face, then ICP fitness."""
    kept: list[ObjectFit] = []
    order = sorted(fits, key=lambda f: (not f.confident, -len(f.face.pixels), -f.fitness))
    for fit in order:
        samples = volume_samples(fit.model, fit.pose_world)
        clashes = [i for i, k in enumerate(kept)
                   if np.mean(contains(k.model, k.pose_world, samples)) > MAX_OVERLAP]
        if not clashes:
            kept.append(fit)
        elif len(clashes) == 1 and kept[clashes[0]].confident == fit.confident:
            rival = kept[clashes[0]]
            faces = (rival.face, fit.face)
            mine, theirs = _explained(fit, faces), _explained(rival, faces)
            # As much explained, with less of the object hidden: that one.
            if mine > EXPLAINS_MORE * theirs or (
                    mine >= theirs / EXPLAINS_MORE
                    and fit.size_error_m < rival.size_error_m - SIZE_ERROR_MARGIN_M):
                kept[clashes[0]] = fit
    return kept


def _unreachable(cell: CellDescription, estimate: BinEstimate, fit: ObjectFit,
                 rim_z_m: float) -> str:
    centre = fit.rectangle.centre_world
    tilt = np.degrees(np.arccos(np.clip(fit.face.normal_world[2], -1, 1)))
    if tilt > MAX_FACE_TILT_DEG:
        return f"face tilted {tilt:.0f} deg (> {MAX_FACE_TILT_DEG:.0f})"
    inner, outer = cell.reach_annulus_m
    radius = float(np.hypot(centre[0], centre[1]))
    if not inner <= radius <= outer:
        return f"outside the reachable annulus ({radius:.2f} m from the base)"
    if fit.lying_cylinder:  # picked on its top line, which no tool lean frees of a wall
        clearance = estimate.pose.wall_clearances_m(centre).min()
        if clearance < cell.arm.end_effector.cup_radius_m + UPRIGHT_WALL_SPARE_M and \
                not _above_rim(cell, fit, rim_z_m):
            return f"face centre {1000 * clearance:.0f} mm from a wall"
    return ""


def _above_rim(cell: CellDescription, fit: ObjectFit, rim_z_m: float) -> bool:
    """A face this high above the rim is reached without the tool going below it: the walls
    are no obstacle (a tea box lying across a jar and the wall's top at seed 10, never picked
    for being by the wall, fell out when the jar was lifted)."""
    return fit.face.mean_z_m > rim_z_m + cell.arm.end_effector.cup_radius_m + \
        ABOVE_RIM_MARGIN_M


def _off_the_walls(pick: Pick, estimate: BinEstimate, cup_radius_m: float) -> Pick | None:
    """The pick moved up to MAX_WALL_SHIFT_M away from a wall it is nearer than the cup radius
    plus LEANING_WALL_SPARE_M, as far as the model's face leaves the lip on it (a soap bar on
    its side against a wall: its face 35 mm wide, seen 15-17 mm from the wall); None where it
    is still that near. Nearer than that no tool lean (the task's ``wall_tilt_deg``) keeps
    the tool off the wall."""
    needed_m = cup_radius_m + LEANING_WALL_SPARE_M
    position = pick.tool_pose_world[:3, 3].copy()
    clearances = estimate.pose.wall_clearances_m(position)
    if clearances.min() >= needed_m:
        return pick
    fit = pick.fit
    local = estimate.pose.in_bin(position)
    face_axes = [axis for axis in range(3) if axis != fit.face_axis]
    normal = fit.face.normal_world
    for axis in (0, 1):
        short_m = needed_m - clearances[axis]
        if short_m <= 0:
            continue
        away = estimate.pose.matrix[:3, :3][:, axis] * -np.sign(local[axis])
        inward = away - normal * float(away @ normal)  # along the face
        inward /= np.linalg.norm(inward)
        short_m /= max(float(inward @ away), 0.5)  # a tilted face's line leaves the wall slower
        half_m = sum(abs(float(inward @ fit.pose_world[:3, a])) * fit.model.size_m[a] / 2
                     for a in face_axes)
        # The object's centre lies under the face's centre.
        room_m = half_m - cup_radius_m + LIP_OVERHANG_M - \
            float((position - fit.pose_world[:3, 3]) @ inward)
        shift_m = min(short_m, MAX_WALL_SHIFT_M, max(room_m, 0.0))
        position = position + inward * shift_m
    if estimate.pose.wall_clearances_m(position).min() < needed_m - 1e-6:
        return None
    tool = pick.tool_pose_world.copy()
    tool[:3, 3] = position
    moved_m = float(np.linalg.norm(position - pick.tool_pose_world[:3, 3]))
    return Pick(fit, tool, pick.clearance_m - moved_m,
                float(np.linalg.norm(position - fit.rectangle.centre_world)))


def _ordered(picks: list[Pick], objects: list[ObjectFit]) -> list[Pick]:
    centres = np.array([o.pose_world[:3, 3] for o in objects]) if objects else np.zeros((0, 3))

    def neighbours(pick: Pick) -> int:
        distance = np.linalg.norm(centres - pick.fit.pose_world[:3, 3], axis=1)
        return int(np.sum((distance > 1e-6) & (distance < NEIGHBOUR_RADIUS_M)))

    return sorted(picks, key=lambda p: (-round(p.fit.face.mean_z_m / Z_TIE_M),
                                        neighbours(p), p.offset_from_centre_m))
