"""Perception on analytic RGB-D images (no ROS, no simulator): bin pose, segmentation, face
rectangle, 6D pose and pick point, against the exact scene that made the images."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from synthetic_scene import bin_boxes, object_box, object_cylinder, render, table_box

from benchmarks.scoring import pick_on_face, rotation_error_deg
from cell_core.description import BinPose
from cell_core.poses import transform_points
from perception_node.bin_detection import BinNotFound, detect_bin
from perception_node.detector import BadFrame, detect_bin_contents, unique_objects
from perception_node.model_fit import (
    PIN_SLACK_M,
    FaceRectangle,
    ObjectFit,
    disc_centre,
    face_rectangle,
    pin_to_measured,
)
from perception_node.point_cloud import filtered_depth_m, world_points
from perception_node.segmentation import Face, segment_faces

CAMERA = "source_camera"


@pytest.fixture(scope="module")
def bin_pose(cell):
    nominal = cell.bins["source"].nominal
    return BinPose((nominal.center_xy_m[0] + 0.012, nominal.center_xy_m[1] - 0.008),
                   nominal.yaw_rad + np.radians(3.0), nominal.inner_size_m)


def floor_z(cell):
    return cell.bins["source"].floor_thickness_m


def in_bin(bin_pose, x, y, z):
    return transform_points(bin_pose.matrix, np.array([[x, y, z]]))[0]


def scene(cell, bin_pose, objects, noise_m=0.0):
    boxes = [table_box(cell)] + bin_boxes(cell, "source", bin_pose) + objects
    return render(cell.cameras[CAMERA], boxes, noise_m)


def test_bin_pose_from_depth(cell, bin_pose):
    _, depth = scene(cell, bin_pose, [], noise_m=0.002)
    camera = cell.cameras[CAMERA]
    estimate = detect_bin(world_points(depth, camera.camera_matrix, camera.extrinsics.matrix),
                          cell.bins["source"])
    error_m = np.linalg.norm(np.array(estimate.pose.center_xy_m) - bin_pose.center_xy_m)
    assert error_m < 0.002
    assert abs(np.degrees(estimate.pose.yaw_rad - bin_pose.yaw_rad)) < 0.3
    np.testing.assert_allclose(estimate.pose.inner_size_m[:2], bin_pose.inner_size_m[:2],
                               atol=0.006)


def test_no_bin_in_view_is_a_clear_error(cell):
    camera = cell.cameras[CAMERA]
    depth = np.full((camera.height_px, camera.width_px), 2.0)
    with pytest.raises(BinNotFound, match="rim points"):
        detect_bin(world_points(depth, camera.camera_matrix, camera.extrinsics.matrix),
                   cell.bins["source"])


def test_segmentation_separates_touching_and_stacked_boxes(cell, bin_pose):
    tea, soap, cube = (cell.objects[n] for n in ("tea_box", "soap_bar", "cube"))
    z0 = floor_z(cell)
    yaw = bin_pose.yaw_rad
    objects = [
        object_box(tea, in_bin(bin_pose, -0.05, 0.0, z0 + 0.03), (0, 0, yaw)),
        # touching the tea box's end
        object_box(soap, in_bin(bin_pose, 0.07 + 0.045, 0.0, z0 + 0.0175), (0, 0, yaw)),
        # stacked on the tea box
        object_box(cube, in_bin(bin_pose, -0.08, 0.0, z0 + 0.06 + 0.025), (0, 0, yaw + 0.3)),
    ]
    rgb, depth = scene(cell, bin_pose, objects)
    camera = cell.cameras[CAMERA]
    points = world_points(filtered_depth_m(depth), camera.camera_matrix,
                          camera.extrinsics.matrix)
    faces = segment_faces(points, rgb, bin_pose, cell.bins["source"])
    tops = [f for f in faces if f.normal_world[2] > 0.95]
    heights = sorted(round(f.mean_z_m, 3) for f in tops)
    assert len(tops) == 3, heights
    np.testing.assert_allclose(heights, [z0 + 0.035, z0 + 0.06, z0 + 0.11], atol=0.002)
    soap_top = min(tops, key=lambda f: f.mean_z_m)
    rect = face_rectangle(soap_top)
    assert abs(rect.long_m - 0.09) < 0.008 and abs(rect.short_m - 0.06) < 0.008


def test_pose_and_pick_point(cell, bin_pose):
    z0 = floor_z(cell)
    truth = {
        "cereal_box": (in_bin(bin_pose, 0.06, 0.02, z0 + 0.025), (0, 0, bin_pose.yaw_rad + 0.4)),
        "cube": (in_bin(bin_pose, -0.12, -0.06, z0 + 0.025), (0.0, 0.0, 0.7)),
    }
    objects = [object_box(cell.objects[name], p, rpy) for name, (p, rpy) in truth.items()]
    rgb, depth = scene(cell, bin_pose, objects, noise_m=0.001)
    camera = cell.cameras[CAMERA]
    detection = detect_bin_contents(cell, CAMERA, rgb, depth, camera.camera_matrix)
    found = {fit.model.name: fit for fit in detection.objects}
    assert set(found) == {"cereal_box", "cube"}
    for name, (position, rpy) in truth.items():
        fit = found[name]
        assert np.linalg.norm(fit.pose_world[:3, 3] - position) < 0.003, name
        true_rotation = Rotation.from_euler("xyz", rpy).as_matrix()
        # The cube's top is about 15 px wide at this range: its normal is good to ~2-3 deg.
        limit_deg = 3.0 if name == "cube" else 2.0
        assert rotation_error_deg(fit.model, fit.pose_world[:3, :3], true_rotation) < limit_deg
    assert len(detection.picks) == 2
    assert detection.picks[0].fit.model.name in truth
    cup = cell.arm.end_effector.cup_radius_m
    for pick in detection.picks:
        model = pick.fit.model
        position, rpy = truth[model.name]
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = Rotation.from_euler("xyz", rpy).as_matrix(), position
        assert pick_on_face(model, pose, pick.tool_pose_world, cup)
        assert pick.tool_pose_world[2, 2] < -0.99  # approach straight down onto a flat top


def test_partially_covered_box_keeps_its_true_centre(cell, bin_pose):
    shoe, soap = cell.objects["shoe_box"], cell.objects["soap_bar"]
    z0 = floor_z(cell)
    yaw = bin_pose.yaw_rad
    shoe_centre = in_bin(bin_pose, 0.0, 0.0, z0 + 0.05)
    objects = [object_box(shoe, shoe_centre, (0, 0, yaw)),
               object_box(soap, in_bin(bin_pose, 0.10, 0.0, z0 + 0.1 + 0.0175),
                          (0, 0, yaw + np.pi / 2))]
    rgb, depth = scene(cell, bin_pose, objects, noise_m=0.001)
    camera = cell.cameras[CAMERA]
    detection = detect_bin_contents(cell, CAMERA, rgb, depth, camera.camera_matrix)
    shoe_fit = next(f for f in detection.objects if f.model.name == "shoe_box")
    assert np.linalg.norm(shoe_fit.pose_world[:3, 3] - shoe_centre) < 0.005
    assert detection.picks[0].fit.model.name == "soap_bar"  # the highest first


def test_empty_bin_reports_empty_and_no_picks(cell, bin_pose):
    rgb, depth = scene(cell, bin_pose, [], noise_m=0.001)
    camera = cell.cameras[CAMERA]
    detection = detect_bin_contents(cell, CAMERA, rgb, depth, camera.camera_matrix)
    assert detection.empty and not detection.picks and not detection.objects


def test_mismatched_images_are_refused(cell, bin_pose):
    rgb, depth = scene(cell, bin_pose, [])
    camera = cell.cameras[CAMERA]
    with pytest.raises(BadFrame, match="sizes disagree"):
        detect_bin_contents(cell, CAMERA, rgb[::2, ::2], depth, camera.camera_matrix)
    with pytest.raises(BadFrame, match="camera_info"):
        detect_bin_contents(cell, CAMERA, rgb, depth, camera.camera_matrix, (640, 480))


def test_nan_depth_is_invalid_not_a_point(cell, bin_pose):
    cereal = cell.objects["cereal_box"]
    objects = [object_box(cereal, in_bin(bin_pose, 0.0, 0.0, floor_z(cell) + 0.025),
                          (0, 0, bin_pose.yaw_rad))]
    rgb, depth = scene(cell, bin_pose, objects)
    depth[100:140, 150:230] = np.nan  # a hole over part of the bin
    camera = cell.cameras[CAMERA]
    detection = detect_bin_contents(cell, CAMERA, rgb, depth, camera.camera_matrix)
    assert detection.invalid_px > 0
    for pick in detection.picks:
        assert np.all(np.isfinite(pick.tool_pose_world))


def test_soap_bar_on_its_side_is_picked_on_its_narrow_face(cell, bin_pose):
    """A 35 mm face fits the 30 mm cup, though edge pixels leave no pixel with cup + margin."""
    soap = cell.objects["soap_bar"]
    z0 = floor_z(cell)
    centre = in_bin(bin_pose, 0.02, 0.0, z0 + 0.03)
    objects = [object_box(soap, centre, (np.pi / 2, 0.0, bin_pose.yaw_rad))]
    rgb, depth = scene(cell, bin_pose, objects, noise_m=0.001)
    camera = cell.cameras[CAMERA]
    detection = detect_bin_contents(cell, CAMERA, rgb, depth, camera.camera_matrix)
    assert [f.model.name for f in detection.objects] == ["soap_bar"], detection.rejected
    assert len(detection.picks) == 1, detection.rejected
    pick = detection.picks[0]
    truth = np.eye(4)
    truth[:3, :3] = Rotation.from_euler("xyz", (np.pi / 2, 0.0, bin_pose.yaw_rad)).as_matrix()
    truth[:3, 3] = centre
    assert pick_on_face(soap, truth, pick.tool_pose_world, cell.arm.end_effector.cup_radius_m)
    assert abs(pick.tool_pose_world[2, 3] - (z0 + 0.06)) < 0.004  # on the 60 mm high top


def test_a_narrow_face_seen_narrower_than_the_lip_is_not_picked(cell, bin_pose):
    """The soap bar on its side, with a strip along one long edge of its 35 mm face hidden
    (a wall or a taller neighbour in front of it): 26 mm of its width seen, where the fit
    puts the face across it is a guess, and no pick is offered on it; 30 mm seen, it is."""
    import dataclasses

    from perception_node.model_fit import face_rectangle
    from perception_node.pick_point import _on_narrow_face

    soap = cell.objects["soap_bar"]
    centre = in_bin(bin_pose, 0.02, 0.0, floor_z(cell) + 0.03)
    objects = [object_box(soap, centre, (np.pi / 2, 0.0, bin_pose.yaw_rad))]
    rgb, depth = scene(cell, bin_pose, objects, noise_m=0.001)
    camera = cell.cameras[CAMERA]
    [fit] = detect_bin_contents(cell, CAMERA, rgb, depth, camera.camera_matrix).objects
    cup_radius_m = cell.arm.end_effector.cup_radius_m
    seen = face_rectangle(fit.face)
    across = (fit.face.points_world - seen.centre_world) @ seen.short_axis_world

    def seen_only(width_m):
        keep = across <= width_m - seen.short_m / 2
        face = dataclasses.replace(fit.face, points_world=fit.face.points_world[keep],
                                   pixels=fit.face.pixels[keep])
        return dataclasses.replace(fit, face=face)

    assert _on_narrow_face(fit, cup_radius_m) is not None  # as seen, whole
    assert face_rectangle(seen_only(0.030).face).short_m == pytest.approx(0.030, abs=0.0015)
    assert _on_narrow_face(seen_only(0.030), cup_radius_m) is not None
    assert _on_narrow_face(seen_only(0.026), cup_radius_m) is None


def _lying_cylinder_and_pick(cell, bin_pose, model, centre, rpy, tea_box_xy):
    """(fit, pick) of the ``model`` cylinder at ``centre``, ``rpy``, seen with a tea box lying
    at ``tea_box_xy`` in the bin; fails where it is not fitted as a lying cylinder."""
    neighbour = object_box(cell.objects["tea_box"],
                           in_bin(bin_pose, *tea_box_xy, floor_z(cell) + 0.03),
                           (0.0, 0.0, bin_pose.yaw_rad))
    rgb, depth = scene(cell, bin_pose, [object_cylinder(model, centre, rpy), neighbour],
                       noise_m=0.001)
    camera = cell.cameras[CAMERA]
    detection = detect_bin_contents(cell, CAMERA, rgb, depth, camera.camera_matrix)
    fits = {f.model.name: f for f in detection.objects}
    assert model.name in fits, detection.rejected
    fit = fits[model.name]
    assert fit.lying_cylinder
    pick = next((p for p in detection.picks if p.fit is fit), None)
    assert pick is not None, detection.rejected
    return fit, pick


@pytest.mark.parametrize("name, yaw", [("can", 0.3), ("jar", 1.4)])
def test_lying_cylinder_is_fitted_and_picked_on_its_top_line(cell, bin_pose, name, yaw):
    model = cell.objects[name]
    z0 = floor_z(cell)
    centre = in_bin(bin_pose, 0.03, -0.02, z0 + model.radius_m)
    rpy = (np.pi / 2, 0.0, bin_pose.yaw_rad + yaw)  # axis horizontal
    fit, pick = _lying_cylinder_and_pick(cell, bin_pose, model, centre, rpy, (-0.12, 0.08))
    truth_axis = Rotation.from_euler("xyz", rpy).as_matrix()[:, 2]
    assert abs(float(fit.pose_world[:3, 2] @ truth_axis)) > np.cos(np.radians(3.0))
    # Across the axis and in height the centre is fixed by the circle; along it, by the ends.
    assert np.linalg.norm(fit.pose_world[:3, 3] - centre) < 0.006
    top = centre + np.array([0.0, 0.0, model.radius_m])
    assert np.linalg.norm(pick.tool_pose_world[:3, 3] - top) < 0.008
    assert pick.tool_pose_world[2, 2] < -0.99  # straight down onto the top line


def test_standing_cylinder_is_not_taken_for_a_lying_one(cell, bin_pose):
    model = cell.objects["can"]
    z0 = floor_z(cell)
    centre = in_bin(bin_pose, 0.0, 0.0, z0 + model.size_m[2] / 2)
    rgb, depth = scene(cell, bin_pose, [object_cylinder(model, centre, (0, 0, 0))],
                       noise_m=0.001)
    camera = cell.cameras[CAMERA]
    detection = detect_bin_contents(cell, CAMERA, rgb, depth, camera.camera_matrix)
    assert [f.lying_cylinder for f in detection.objects] == [False], detection.rejected
    assert detection.picks and abs(detection.picks[0].tool_pose_world[2, 3]
                                   - (z0 + model.size_m[2])) < 0.004


@pytest.mark.parametrize("name, yaw, tilt_deg", [("jar", 0.4, 13.0), ("jar", 1.9, -10.0),
                                                 ("can", 2.6, 15.0)])
def test_a_lying_cylinder_tilted_on_the_pile_is_fitted_along_its_tilt(cell, bin_pose, name, yaw,
                                                                      tilt_deg):
    """At seed 15 a jar lay on its side on top of the pile, its axis 13 deg from level. Fitted
    only about level axes, its side was no circle; it was never picked, and rolled out of the
    bin when what it lay on was lifted. The fit searches tilted axes, and the pick on its top
    line is square to the side."""
    model = cell.objects[name]
    z0 = floor_z(cell)
    tilt = np.radians(tilt_deg)
    heading = bin_pose.yaw_rad + yaw
    axis = np.array([np.cos(tilt) * np.cos(heading), np.cos(tilt) * np.sin(heading),
                     np.sin(tilt)])
    up = np.array([-np.sin(tilt) * np.cos(heading), -np.sin(tilt) * np.sin(heading),
                   np.cos(tilt)])  # perpendicular to the axis, the side's top line's normal
    rotation = np.stack([up, np.cross(axis, up), axis], axis=1)
    # Its low end's rim just above the floor (what holds the other end up is left out).
    lowest = model.size_m[2] / 2 * abs(np.sin(tilt)) + model.radius_m * np.cos(tilt)
    centre = in_bin(bin_pose, 0.02, 0.01, z0 + lowest + 0.002)
    rpy = Rotation.from_matrix(rotation).as_euler("xyz")
    fit, pick = _lying_cylinder_and_pick(cell, bin_pose, model, centre, rpy, (-0.13, -0.07))
    assert abs(float(fit.pose_world[:3, 2] @ axis)) > np.cos(np.radians(3.0))
    assert np.linalg.norm(fit.pose_world[:3, 3] - centre) < 0.008
    # On the top line, within the part the camera saw, with the cup square to the side.
    offset = pick.tool_pose_world[:3, 3] - centre
    along = float(offset @ axis)
    assert abs(along) < model.size_m[2] / 2 - model.radius_m / 2
    assert np.linalg.norm(offset - along * axis - model.radius_m * up) < 0.004
    assert float(pick.tool_pose_world[:3, 2] @ -up) > np.cos(np.radians(3.0))


def test_two_jars_touching_side_by_side_are_two_objects(cell, bin_pose):
    """Their lids, of one height and colour, are one region; no model fits it, and it is
    split where it narrows (seed 13: both jars left in the source bin, "none pickable")."""
    model = cell.objects["jar"]
    z0 = floor_z(cell)
    centres = [in_bin(bin_pose, x, 0.02, z0 + model.size_m[2] / 2)
               for x in (-model.radius_m, model.radius_m + 0.0005)]
    rgb, depth = scene(cell, bin_pose, [object_cylinder(model, c, (0, 0, 0)) for c in centres],
                       noise_m=0.001)
    camera = cell.cameras[CAMERA]
    detection = detect_bin_contents(cell, CAMERA, rgb, depth, camera.camera_matrix)
    assert detection.faces == 1  # one region, one plane
    assert [o.model.name for o in detection.objects] == ["jar", "jar"], detection.rejected
    found = sorted(o.pose_world[:3, 3].tolist() for o in detection.objects)
    for seen, truth in zip(found, sorted(c.tolist() for c in centres), strict=True):
        assert np.linalg.norm(np.subtract(seen, truth)[:2]) < 0.005, (seen, truth)
    assert len(detection.picks) == 2


def test_a_box_face_is_not_split_along_its_middle(cell, bin_pose):
    from perception_node.segmentation import segment_faces, split_at_necks

    shoe = cell.objects["shoe_box"]
    z0 = floor_z(cell)
    rgb, depth = scene(cell, bin_pose, [object_box(shoe, in_bin(bin_pose, 0.0, 0.0, z0 + 0.05),
                                                   (0, 0, bin_pose.yaw_rad + 0.3))],
                       noise_m=0.001)
    points = world_points(filtered_depth_m(depth), cell.cameras[CAMERA].camera_matrix,
                          cell.cameras[CAMERA].extrinsics.matrix)
    faces = segment_faces(points, rgb, bin_pose, cell.bins["source"])
    assert len(faces) == 1
    assert split_at_necks(faces[0], points, rgb) == []


def test_height_grid_shows_the_pile_and_the_floor(cell, bin_pose):
    z0 = floor_z(cell)
    shoe = cell.objects["shoe_box"]
    centre = in_bin(bin_pose, -0.08, 0.0, z0 + 0.05)
    rgb, depth = scene(cell, bin_pose, [object_box(shoe, centre, (0, 0, bin_pose.yaw_rad))],
                       noise_m=0.001)
    camera = cell.cameras[CAMERA]
    grid = detect_bin_contents(cell, CAMERA, rgb, depth, camera.camera_matrix).heights
    assert grid.highest_under(centre[:2], 0.03, np.nan) == pytest.approx(z0 + 0.10, abs=0.004)
    free = in_bin(bin_pose, 0.15, 0.08, 0.0)[:2]  # the +x end: floor only
    assert grid.highest_under(free, 0.02, np.nan) == pytest.approx(z0, abs=0.004)


def test_height_grid_edge_cells_of_an_empty_bin_read_the_floor_not_the_walls(cell, bin_pose):
    z0 = floor_z(cell)
    rgb, depth = scene(cell, bin_pose, [], noise_m=0.001)
    camera = cell.cameras[CAMERA]
    grid = detect_bin_contents(cell, CAMERA, rgb, depth, camera.camera_matrix).heights
    seen = grid.top_z_m[np.isfinite(grid.top_z_m)]
    assert seen.size >= 0.9 * grid.top_z_m.size, grid.top_z_m
    assert float(seen.max()) == pytest.approx(z0, abs=0.004), np.round(grid.top_z_m, 3)


def test_hidden_rim_falls_back_to_the_last_measured_bin(cell, bin_pose):
    camera = cell.cameras[CAMERA]
    rgb, depth = scene(cell, bin_pose, [], noise_m=0.001)
    first = detect_bin_contents(cell, CAMERA, rgb, depth, camera.camera_matrix)
    assert first.bin_measured
    hidden = depth.copy()
    hidden[:, : depth.shape[1] // 2] = 0.0  # half the image without depth: one wall unseen
    with pytest.raises(BinNotFound):
        detect_bin_contents(cell, CAMERA, rgb, hidden, camera.camera_matrix)
    again = detect_bin_contents(cell, CAMERA, rgb, hidden, camera.camera_matrix,
                                last_bin=first.bins["source"])
    assert not again.bin_measured and again.bins["source"] is first.bins["source"]


def _face_from_points(points_world: np.ndarray, normal) -> Face:
    normal = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    return Face(np.zeros((len(points_world), 2), int), points_world, normal,
                points_world.mean(axis=0), 0.0, np.zeros(3), np.zeros((1, 1), bool))


def _disc_points(centre, radius_m, tilt_deg, keep):
    """Points 1.5 mm apart on a disc of ``radius_m`` tilted about world x, where ``keep``
    (in the disc's own plane coordinates) is true."""
    a = np.arange(-radius_m, radius_m + 1e-9, 0.0015)
    x, y = [g.ravel() for g in np.meshgrid(a, a)]
    inside = (np.hypot(x, y) <= radius_m) & keep(x, y)
    rotation = Rotation.from_euler("x", tilt_deg, degrees=True).as_matrix()
    local = np.stack([x[inside], y[inside], np.zeros(inside.sum())], axis=1)
    return local @ rotation.T + centre, rotation[:, 2]


def test_a_disc_with_a_chord_cut_off_is_placed_by_its_rim():
    """A tilted can's top where its side strip went to neither region: 50 of 66 mm seen."""
    centre = np.array([0.4, -0.35, 0.14])
    points, normal = _disc_points(centre, 0.033, 20.0, lambda x, y: y < 0.033 - 0.016)
    assert face_rectangle(_face_from_points(points, normal)).short_m < 0.052  # cut: too short
    found = disc_centre(_face_from_points(points, normal), 0.033)
    assert found is not None
    assert np.linalg.norm(found[0] - centre) < 0.0015, found


def test_a_strip_or_half_a_disc_is_not_taken_for_a_cut_disc():
    centre = np.array([0.4, -0.35, 0.14])
    a = np.arange(-0.0445, 0.0445, 0.0015)
    b = np.arange(-0.015, 0.015, 0.0015)
    x, y = [g.ravel() for g in np.meshgrid(a, b)]  # a lying jar's flat-looking side strip
    strip = np.stack([x, y, np.zeros_like(x)], axis=1) + centre
    assert disc_centre(_face_from_points(strip, (0, 0, 1)), 0.0445) is None
    half, normal = _disc_points(centre, 0.045, 0.0, lambda x, y: y < -0.01)
    assert disc_centre(_face_from_points(half, normal), 0.045) is None


def test_a_box_over_a_wall_on_top_of_the_pile_keeps_its_whole_face(cell, bin_pose):
    """Above the rim an object may hang out over a wall: its face is not cut at the wall."""
    tea, shoe = cell.objects["tea_box"], cell.objects["shoe_box"]
    z0 = floor_z(cell)
    length, width, height = bin_pose.inner_size_m
    # The tea box (140 mm) lies across the +y wall, 50 mm of it outside, on a shoe box.
    tea_centre = in_bin(bin_pose, 0.0, width / 2 - 0.02, z0 + height + 0.035)
    objects = [object_box(shoe, in_bin(bin_pose, 0.0, width / 2 - 0.08, z0 + height - 0.045),
                          (0, 0, bin_pose.yaw_rad)),
               object_box(tea, tea_centre, (0, 0, bin_pose.yaw_rad + np.pi / 2))]
    rgb, depth = scene(cell, bin_pose, objects, noise_m=0.001)
    camera = cell.cameras[CAMERA]
    detection = detect_bin_contents(cell, CAMERA, rgb, depth, camera.camera_matrix)
    fits = {f.model.name: f for f in detection.objects}
    assert "tea_box" in fits, detection.rejected
    assert np.linalg.norm(fits["tea_box"].pose_world[:3, 3] - tea_centre) < 0.005


def test_of_two_poses_that_explain_both_faces_the_one_hiding_less_is_kept(cell):
    """A soap bar on its edge shows two faces that both run along its length; from the bigger
    one, with its ends taken as hidden, the bar could lie 22 mm further along and still explain
    every point seen. The pose that needs nothing hidden (the smaller size error) is kept."""
    soap = cell.objects["soap_bar"]
    truth = np.eye(4)
    truth[:3, :3] = Rotation.from_euler("x", 45.0, degrees=True).as_matrix()
    truth[:3, 3] = (0.45, -0.35, 0.06)
    shifted = truth.copy()
    shifted[:3, 3] += 0.022 * truth[:3, 0]  # along the length: both faces still on it
    half = np.array(soap.size_m) / 2
    a = np.arange(-0.03, 0.03, 0.002)

    def face_points(axis, other):  # on the truth's +axis face, |x| < 30 mm
        grid_x, grid_o = [g.ravel() for g in np.meshgrid(a, np.linspace(
            -0.9 * half[other], 0.9 * half[other], 10))]
        local = np.zeros((grid_x.size, 3))
        local[:, 0], local[:, other], local[:, axis] = grid_x, grid_o, half[axis]
        return local @ truth[:3, :3].T + truth[:3, 3], truth[:3, axis]

    big, small = face_points(2, 1), face_points(1, 2)
    rect = face_rectangle(_face_from_points(*big))
    fits = [ObjectFit(soap, shifted, _face_from_points(*big), rect, 2, 0.95, 0.001, 0.007),
            ObjectFit(soap, truth, _face_from_points(*small[:1], small[1]), rect, 1, 0.95,
                      0.001, 0.002)]
    fits[0] = dataclasses.replace(fits[0], face=_face_from_points(
        np.concatenate([big[0], big[0][:50]]), big[1]))  # the bigger face: more pixels
    kept = unique_objects(fits)
    assert len(kept) == 1
    assert kept[0].pose_world is truth


def test_icp_may_not_move_a_measured_face_centre_beyond_the_slack(cell):
    """Along a side seen whole the face centre is measured: ICP's shift there is cut back to
    PIN_SLACK_M; along a side with a hidden end, and along the normal, it is kept."""
    jar = cell.objects["jar"]
    rect = FaceRectangle(np.array([0.4, -0.35, 0.1]), np.array([1.0, 0.0, 0.0]),
                         np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]), 0.09, 0.09)
    pose = np.eye(4)
    pose[:3, 3] = rect.centre_world - [0.0, 0.0, jar.size_m[2] / 2]
    pulled = pose.copy()
    pulled[:3, 3] += [0.008, 0.006, 0.001]  # what ICP did
    pinned = pin_to_measured(pulled, jar, 2, rect, rect.centre_world, [rect.long_axis_world])
    np.testing.assert_allclose(pinned[:3, 3] - pose[:3, 3], [PIN_SLACK_M, 0.006, 0.001],
                               atol=1e-9)
    assert pin_to_measured(pulled, jar, 2, rect, rect.centre_world, []) is pulled


def test_a_face_by_a_wall_is_picked_off_the_wall_as_far_as_its_face_allows(cell, bin_pose):
    """Below the rim, a pick nearer a wall than the cup radius + 4.5 mm is moved along its
    face, up to 4 mm and as far as the face leaves the lip on it (the task leans the tool
    away from the wall there); what is still nearer is refused. A face well above the rim is
    reached without going near the walls: at seed 10 a tea box lying on a wall's top, never
    picked for being 20 mm from it, fell out of the bin when the jar under it was lifted."""
    from perception_node.detector import LEANING_WALL_SPARE_M, MAX_WALL_SHIFT_M, _off_the_walls

    soap, shoe = cell.objects["soap_bar"], cell.objects["shoe_box"]
    z0 = floor_z(cell)
    length, width, height = bin_pose.inner_size_m
    camera = cell.cameras[CAMERA]
    needed_m = cell.arm.end_effector.cup_radius_m + LEANING_WALL_SPARE_M

    def to_wall_m(pose_world, estimate_pose=bin_pose):
        local = transform_points(np.linalg.inv(estimate_pose.matrix), pose_world[None, :3, 3])
        return length / 2 - local[0, 0]

    # A soap bar standing on its long narrow side against the +x wall (its 35 mm wide face
    # centre 17.5 mm from it) or 1 mm off it, on the floor or carried above the rim by a
    # shoe box.
    on_side = (0, np.pi / 2, bin_pose.yaw_rad)
    for above_rim, off_wall_m in ((True, 0.001), (False, 0.001), (False, 0.0)):
        bottom_z = z0 + height + 0.01 if above_rim else z0
        centre = in_bin(bin_pose, length / 2 - 0.0175 - off_wall_m, 0.0, bottom_z + 0.045)
        objects = [object_box(soap, centre, on_side)]
        if above_rim:  # the shoe box on its 15 cm side, its top 1 cm above the rim
            objects.append(object_box(shoe, in_bin(bin_pose, length / 2 - 0.13, 0.0,
                                                   z0 + height - 0.065),
                                      (np.pi / 2, 0, bin_pose.yaw_rad)))
        rgb, depth = scene(cell, bin_pose, objects, noise_m=0.001)
        detection = detect_bin_contents(cell, CAMERA, rgb, depth, camera.camera_matrix)
        picks = [p for p in detection.picks if p.fit.model.name == "soap_bar"]
        assert picks, (above_rim, off_wall_m, detection.rejected)
        pick = picks[0].tool_pose_world
        if not above_rim:
            estimate = detection.bins["source"].pose
            assert to_wall_m(pick, estimate) >= needed_m - 1e-6
            # the lip still on the face: its centre within 3.5 mm of the face's centre line
            assert abs(to_wall_m(pick) - 0.0175 - off_wall_m) < 0.0035, to_wall_m(pick)
    # The same bar against a bin measured 0.5 mm, then 6 mm nearer it: moved along its
    # face, then refused (4 mm at most, and no farther than the face leaves the lip on it).
    fit_pick = picks[0]
    measured = detection.bins["source"]
    for nearer_m, refused in ((0.0005, False), (0.006, True)):
        shifted = BinPose(tuple(np.asarray(measured.pose.center_xy_m) - nearer_m * np.array(
            [np.cos(measured.pose.yaw_rad), np.sin(measured.pose.yaw_rad)])),
            measured.pose.yaw_rad, measured.pose.inner_size_m)
        moved = _off_the_walls(fit_pick, dataclasses.replace(measured, pose=shifted),
                               cell.arm.end_effector.cup_radius_m)
        if refused:
            assert moved is None
        else:
            assert moved is not None
            assert to_wall_m(moved.tool_pose_world, shifted) >= needed_m - 1e-6
            offset_m = np.linalg.norm(moved.tool_pose_world[:3, 3] -
                                      fit_pick.tool_pose_world[:3, 3])
            assert 0.0003 < offset_m <= MAX_WALL_SHIFT_M + 1e-9
