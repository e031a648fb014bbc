"""Acceptance 6 and 8 of issue 2 over DDS: depth back-projected with the published camera_info
and the described extrinsics against ground truth, and seeded scenes with /sim/reset. Ground
truth is read here to score the driver; no node of the cell reads it."""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import PoseArray
from graph_probe import QOS
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger
from test_suction import flat_box, summary

from cell_core.camera_geometry import back_project
from cell_core.msg_to_numpy import (
    camera_matrix_from_info,
    depth_image_to_metres,
    image_to_array,
    time_to_seconds,
)
from cell_core.poses import transform_points
from sim_bridge_node.node import LATCHED


def test_depth_back_projection_matches_ground_truth_top_face(sim_bridge_factory, cell):
    with sim_bridge_factory(object_count=4, seed=3, depth_noise=False) as (probe, _):
        camera = "source_camera"
        probe.subscribe_camera(camera)
        description = cell.cameras[camera]

        def frame():
            keys = [f"{camera}/{k}" for k in ("depth", "info", "mask")]
            msgs = [probe.get(k) for k in keys]
            if any(m is None for m in msgs) or len({m.header.stamp.nanosec for m in msgs}) != 1:
                return None
            return msgs

        depth_msg, info_msg, mask_msg = probe.wait_for(frame, 60.0, "a synchronized frame")
        assert depth_msg.encoding == "16UC1" and depth_msg.header.frame_id.endswith(
            "_optical_frame")
        k = camera_matrix_from_info(info_msg)
        np.testing.assert_allclose(k, description.camera_matrix)
        np.testing.assert_allclose(np.array(info_msg.p).reshape(3, 4)[:, :3], k)
        points = transform_points(description.extrinsics.matrix,
                                  back_project(depth_image_to_metres(depth_msg), k).reshape(-1, 3))
        mask = image_to_array(mask_msg).ravel()
        index, pose, top, _ = flat_box(probe, cell)
        on_top = (mask == index + 1) & (np.abs(points[:, 2] - top) < 0.02)
        assert on_top.sum() > 50
        heights = points[on_top, 2]
        assert abs(np.median(heights) - top) < 0.003, (np.median(heights), top)
        inside = np.abs((points[on_top] - pose[:3, 3]) @ pose[:3, :2])
        assert np.all(inside <= np.array(cell.objects[summary(probe)[
            f"object_{index}"].split()[0]].size_m[:2]) / 2 + 0.006)


def initial_positions(probe, previous_stamp=None):
    def fresh():
        msg = probe.get("initial")
        return msg if msg is not None and msg.header.stamp != previous_stamp else None
    msg = probe.wait_for(fresh, 30.0, "sim/initial_objects")
    return msg.header.stamp, np.array([[p.position.x, p.position.y, p.position.z]
                                       for p in msg.poses])


def test_same_seed_same_scene_and_reset_changes_it(sim_bridge_factory):
    scenes = []
    for _ in range(2):
        with sim_bridge_factory(object_count=6, seed=11, cameras_enabled=False) as (probe, _):
            probe.subscribe(PoseArray, "sim/initial_objects", "initial", LATCHED)
            stamp, positions = initial_positions(probe)
            scenes.append((summary(probe), positions))
            if len(scenes) == 2:
                response = probe.call(probe.reset_client, Trigger.Request(), timeout_s=60.0)
                assert response.success, response.message
                probe.wait_for(lambda: summary(probe).get("seed") == "12", 30.0, "seed 12")
                _, after = initial_positions(probe, stamp)
    (first_summary, first), (second_summary, second) = scenes
    assert {k: v for k, v in first_summary.items() if k.startswith("object_")} == {
        k: v for k, v in second_summary.items() if k.startswith("object_")}
    np.testing.assert_array_equal(first, second)  # bit-identical: same seed, same scene
    assert after.shape != first.shape or np.max(np.abs(after - first)) > 0.01


def test_a_capture_renders_that_camera_at_once_between_streamed_frames(sim_bridge_factory):
    """With a stream of one frame per 20 s of sim time, each frame that comes within 3 s
    of a call to <camera>/capture is the captured one: stamped after the call, from the camera
    asked for only."""
    with sim_bridge_factory(object_count=2, seed=4, camera_rate_hz=0.05,
                            real_time_factor=1.0) as (probe, _):
        cameras = ("source_camera", "target_camera")
        stamps = {camera: [] for camera in cameras}
        for camera in cameras:
            probe.node.create_subscription(
                Image, f"{camera}/color/image_raw",
                lambda m, c=camera: stamps[c].append(time_to_seconds(m.header.stamp)), QOS)
        client = probe.node.create_client(Trigger, "source_camera/capture")
        probe.wait_for(lambda: all(stamps.values()), 30.0, "the first streamed frames")
        probe.wait_sim_time(0.5)
        streamed = {camera: len(s) for camera, s in stamps.items()}
        for capture in range(3):
            asked_s = probe.clock_s
            response = probe.call(client, Trigger.Request(), timeout_s=10.0)
            assert response.success, response.message
            probe.wait_for(lambda n=streamed["source_camera"] + capture + 1:
                           len(stamps["source_camera"]) >= n, 3.0,
                           f"the frame of capture {capture + 1}")
            assert stamps["source_camera"][-1] >= asked_s
            probe.wait_sim_time(0.3)
        assert len(stamps["source_camera"]) == streamed["source_camera"] + 3
        assert len(stamps["target_camera"]) == streamed["target_camera"], \
            "a camera not asked for rendered a frame"
