"""perception_node over DDS: with the simulated cell, a request returns picks on real objects
and bin poses within tolerance; with bad camera input it answers with a clear status and
publishes no pick."""

from __future__ import annotations

import time

import numpy as np
import pytest
from std_srvs.srv import Trigger
from synthetic_scene import bin_boxes, object_box, render, table_box

from benchmarks.scoring import pick_on_face
from cell_core.msg_to_numpy import pose_msg_to_matrix, time_to_seconds
from cell_core.numpy_to_msg import camera_info_msg, image_msg
from cell_core.poses import transform_points
from sim_bridge_node.scene import sample_scene

SEED = 5


def ground_truth(probe, cell):
    summary = {v.key: v.value for v in probe.get("summary").values}
    poses = [pose_msg_to_matrix(p) for p in probe.get("objects").poses]
    models = [cell.objects[summary[f"object_{i}"].split()[0]] for i in range(len(poses))]
    return list(zip(models, poses, strict=True))


def test_detection_on_the_simulated_cell(perception_factory, cell):
    with perception_factory(sim_parameters={"seed": SEED}) as (probe, perception, _):
        probe.wait_for(lambda: probe.get("summary") is not None and probe.get("objects")
                       is not None, 30.0, "ground truth")
        key = perception.request(probe.clock_s)
        status = perception.status(key)
        assert status["result"] == "ok", status
        assert float(status["image_stamp_s"]) >= float(key)
        # Where its time went, each a duration [ms]: a frame after the request, the queue
        # (nothing before it here), the fit.
        waited = {name: float(status[name]) for name in ("frame_wait_ms", "queue_ms",
                                                         "latency_ms")}
        assert all(0.0 <= ms < 30000.0 for ms in waited.values()), waited
        assert waited["latency_ms"] > 1.0, waited  # a fit of twelve objects is not free
        probe.wait_for(lambda: perception.picks and perception.bins, 10.0, "picks and bins")
        picks = perception.picks[-1]
        assert time_to_seconds(picks.header.stamp) == pytest.approx(
            float(status["image_stamp_s"]), abs=1e-9)
        best = pose_msg_to_matrix(picks.poses[0])
        cup = cell.arm.end_effector.cup_radius_m
        truth = ground_truth(probe, cell)
        assert any(pick_on_face(model, pose, best, cup) for model, pose in truth), \
            f"best pick at {best[:3, 3]} is on no object's face"
        actual = sample_scene(cell, SEED, 0).bins["source"]
        marker = perception.bins[-1].markers[0]
        centre = pose_msg_to_matrix(marker.pose)[:2, 3]
        assert np.linalg.norm(centre - np.array(actual.center_xy_m)) < 0.005
        yaw = np.arctan2(pose_msg_to_matrix(marker.pose)[1, 0],
                         pose_msg_to_matrix(marker.pose)[0, 0])
        assert abs(np.degrees((yaw - actual.yaw_rad + np.pi / 2) % np.pi - np.pi / 2)) < 1.0


@pytest.fixture(scope="module")
def synthetic_frame(cell):
    nominal = cell.bins["source"].nominal
    cereal = cell.objects["cereal_box"]
    centre = transform_points(nominal.matrix, np.array([[0.0, 0.0, 0.035]]))[0]
    boxes = [table_box(cell)] + bin_boxes(cell, "source", nominal) + [
        object_box(cereal, centre, (0.0, 0.0, nominal.yaw_rad))]
    return render(cell.cameras["source_camera"], boxes, noise_m=0.001)


def play(perception, cell, stamp_s, rgb, depth, encoding="32FC1", info=True):
    camera = cell.cameras["source_camera"]
    if info:
        perception.info_pub.publish(camera_info_msg(stamp_s, camera.optical_frame,
                                                    camera.width_px, camera.height_px,
                                                    camera.camera_matrix))
    perception.color_pub.publish(image_msg(stamp_s, camera.optical_frame, rgb, "rgb8"))
    perception.depth_pub.publish(image_msg(stamp_s, camera.optical_frame,
                                           depth.astype(np.float32), encoding))


def answered(probe, perception, key, publish=None, timeout_s=30.0) -> dict:
    """The status of ``key``; ``publish()`` is repeated until it comes (a message sent right
    after discovery can still miss a reader that has not matched the writer yet)."""
    def done():
        if key in perception.statuses:
            return True
        if publish is not None:
            publish()
        return False
    probe.wait_for(done, timeout_s, f"status of {key}", period_s=0.25)
    return perception.status(key)


def expect_failure(probe, perception, key, reason, publish=None, timeout_s=30.0):
    status = answered(probe, perception, key, publish, timeout_s)
    assert status["result"] == "error", status
    assert reason in status["reason"], status
    assert not perception.picks, "a pick was published for a bad frame"


def wait_for_camera_subscribers(probe, perception):
    probe.wait_for(lambda: perception.depth_pub.get_subscription_count() > 0
                   and perception.info_pub.get_subscription_count() > 0, 30.0,
                   "perception's camera subscriptions")


def test_good_synthetic_frame_gives_picks(perception_factory, cell, synthetic_frame):
    rgb, depth = synthetic_frame
    with perception_factory() as (probe, perception, _):
        wait_for_camera_subscribers(probe, perception)
        key = perception.request(10.0)
        status = answered(probe, perception, key,
                          lambda: play(perception, cell, 10.0, rgb, depth))
        assert status["result"] == "ok", status
        probe.wait_for(lambda: perception.picks, 10.0, "picks")


@pytest.mark.parametrize("case, reason", [
    ("no_camera_info", "camera_info"),
    ("sizes_disagree", "sizes disagree"),
    ("nan_depth", "rim points"),
    ("older_than_request", "stamped after the request"),
    ("camera_silent", "stamped after the request"),
])
def test_bad_camera_input_gets_a_status_and_no_pick(perception_factory, cell, synthetic_frame,
                                                    case, reason):
    rgb, depth = synthetic_frame
    with perception_factory(perception_parameters={"request_timeout_s": 4.0}) as \
            (probe, perception, _):
        wait_for_camera_subscribers(probe, perception)
        publish = {
            "no_camera_info": lambda: play(perception, cell, 10.0, rgb, depth, info=False),
            "sizes_disagree": lambda: play(perception, cell, 10.0, rgb, depth[::2, ::2]),
            "nan_depth": lambda: play(perception, cell, 10.0, rgb, np.full_like(depth, np.nan)),
            "older_than_request": lambda: play(perception, cell, 5.0, rgb, depth),
            "camera_silent": None,
        }[case]
        key = perception.request(10.0)
        expect_failure(probe, perception, key, reason, publish)
        # It carries on: a good frame after the bad one is answered with picks.
        good = perception.request(20.0)
        status = answered(probe, perception, good,
                          lambda: play(perception, cell, 20.0, rgb, depth))
        assert status["result"] == "ok", status


def test_a_triggered_camera_is_asked_for_a_frame_and_asked_again_when_it_is_dropped(
        perception_factory, cell, synthetic_frame):
    """A camera that gives a frame only when <camera>/capture is called, and drops the first:
    the request is answered with the frame of a later ask, and the asks are paced."""
    rgb, depth = synthetic_frame
    asks = []

    def capture(_, response):
        asks.append(time.monotonic())
        if len(asks) >= 2:  # the first frame is dropped
            play(perception, cell, 30.0 + len(asks), rgb, depth)
        response.success, response.message = True, "captured"
        return response

    with perception_factory(perception_parameters={"request_timeout_s": 20.0,
                                                   "capture_retry_s": 0.4}) as \
            (probe, perception, _):
        probe.node.create_service(Trigger, "source_camera/capture", capture)
        wait_for_camera_subscribers(probe, perception)
        key = perception.request(10.0)
        status = perception.status(key, timeout_s=25.0)
        assert status["result"] == "ok", status
        assert len(asks) >= 2, asks
        assert float(status["image_stamp_s"]) > 31.0, "answered before any frame was captured"
        gaps = np.diff(asks)
        assert np.all(gaps > 0.3), f"asked again within {gaps.min():.2f} s"
