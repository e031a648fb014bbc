"""The driver contract, interface side (docs/interfaces.md, the driver rows): message types and
QoS, joint-state rate and content, the suction service and vacuum signal, camera images
consistent with their camera_info, and /clock (optional on real hardware). Run against every
driver the fixture in conftest.py starts."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Bool
from std_srvs.srv import SetBool, Trigger

from cell_core.arm_controller import joint_limits_for
from cell_core.msg_to_numpy import time_to_seconds

PUBLISHED = {"/joint_states": "sensor_msgs/msg/JointState", "/gripper/vacuum": "std_msgs/msg/Bool",
             "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray"}
SUBSCRIBED = {"/arm_controller/joint_trajectory": "trajectory_msgs/msg/JointTrajectory",
              "/estop": "std_msgs/msg/Bool"}
CAMERA_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class Recorder:
    """Every message of one topic with its wall receive time, from the probe's own node."""

    def __init__(self, probe, msg_type, topic, qos=CAMERA_QOS):
        self.lock = threading.Lock()
        self.messages: list[tuple[float, object]] = []
        self._subscription = probe.node.create_subscription(msg_type, topic, self._keep, qos)

    def _keep(self, msg):
        with self.lock:
            self.messages.append((time.monotonic(), msg))
            del self.messages[:-2000]

    def since(self, wall_s: float) -> list:
        with self.lock:
            return [m for t, m in self.messages if t >= wall_s]

    def count_since(self, wall_s: float) -> int:
        return len(self.since(wall_s))


def _driver_infos(infos, probe):
    return [i for i in infos if i.node_name != probe.node.get_name()]


def test_topics_services_types_and_qos(driver):
    probe, node = driver.probe, driver.probe.node

    def complete():
        types = dict(node.get_topic_names_and_types())
        return all(types.get(t) == [k] for t, k in {**PUBLISHED, **SUBSCRIBED}.items()) and types
    probe.wait_for(complete, 10.0, "the contract's topics with their types")
    for topic in PUBLISHED:
        publishers = _driver_infos(node.get_publishers_info_by_topic(topic), probe)
        assert publishers, f"the driver publishes nothing on {topic}"
        for info in publishers:
            assert info.qos_profile.reliability == ReliabilityPolicy.RELIABLE, (topic, info)
    for topic in SUBSCRIBED:
        subscriptions = _driver_infos(node.get_subscriptions_info_by_topic(topic), probe)
        assert subscriptions, f"the driver does not subscribe to {topic}"
        for info in subscriptions:  # best effort could drop a trajectory or an e-stop
            assert info.qos_profile.reliability == ReliabilityPolicy.RELIABLE, (topic, info)
    services = dict(node.get_service_names_and_types())
    assert services.get("/gripper/set_suction") == ["std_srvs/srv/SetBool"], services


def test_joint_states_rate_names_and_limits(driver, cell):
    recorder = Recorder(driver.probe, JointState, "joint_states")
    started = time.monotonic()
    time.sleep(3.0)
    messages = recorder.since(started + 0.5)
    wall_s = time.monotonic() - (started + 0.5)
    assert len(messages) > 10, "no joint states"
    stamps = np.array([time_to_seconds(m.header.stamp) for m in messages])
    assert np.all(np.diff(stamps) > 0), "joint-state stamps must increase"
    span_s = stamps[-1] - stamps[0]
    assert (len(stamps) - 1) / span_s >= 0.95 * 100.0, (len(stamps), span_s)
    # A real-time driver: its clock runs with the wall clock.
    assert 0.8 < span_s / wall_s < 1.2, (span_s, wall_s)
    limits = joint_limits_for(cell)
    for msg in messages[::20]:
        assert list(msg.name) == list(cell.arm.joint_names)
        positions, velocities = np.array(msg.position), np.array(msg.velocity)
        assert positions.shape == velocities.shape == (cell.arm.dof,)
        assert np.isfinite(positions).all() and np.isfinite(velocities).all()
        assert np.all(positions >= limits.lower_rad) and np.all(positions <= limits.upper_rad)


def test_suction_service_answers_at_once_and_vacuum_is_signalled(driver):
    probe = driver.probe
    vacuum = Recorder(probe, Bool, "gripper/vacuum")
    started = time.monotonic()
    time.sleep(2.0)
    assert vacuum.count_since(started) >= 0.8 * 20 * 2.0, vacuum.count_since(started)
    client = probe.node.create_client(SetBool, "gripper/set_suction")
    try:
        for on in (True, False):
            asked = time.monotonic()
            response = probe.call(client, SetBool.Request(data=on), timeout_s=5.0)
            assert response.success, response.message
            assert time.monotonic() - asked < 1.0, "the suction service must answer at once"
        released = time.monotonic()
        probe.wait_for(lambda: (m := vacuum.since(released + 0.2)) and not m[-1].data, 2.0,
                       "vacuum false after suction off")
    finally:
        probe.node.destroy_client(client)


def _camera_topics(camera: str) -> dict:
    return {"color": f"{camera}/color/image_raw",
            "depth": f"{camera}/aligned_depth_to_color/image_raw",
            "info": f"{camera}/color/camera_info"}


def test_cameras_consistent_with_camera_info(driver, cell):
    if driver.cameras is False:
        pytest.skip(f"{driver.name} has no cameras (CELL_DRIVER_CAMERAS=0 or the mock default)")
    probe = driver.probe
    published = {t for t, _ in probe.node.get_topic_names_and_types()}
    if driver.cameras is None and not any(f"/{c}/color/image_raw" in published
                                          for c in cell.cameras):
        pytest.skip(f"{driver.name} publishes no camera images")
    for name, camera in cell.cameras.items():
        topics = _camera_topics(name)
        recorders = {key: Recorder(probe, CameraInfo if key == "info" else Image, topic)
                     for key, topic in topics.items()}
        started = time.monotonic()
        time.sleep(3.0)
        for topic in topics.values():
            for info in _driver_infos(probe.node.get_publishers_info_by_topic(topic), probe):
                assert info.qos_profile.reliability == ReliabilityPolicy.RELIABLE, topic
        color = recorders["color"].since(started)
        assert len(color) >= 3, f"{topics['color']}: {len(color)} images in 3 s"
        stamps = [time_to_seconds(m.header.stamp) for m in color]
        rate_hz = (len(stamps) - 1) / (stamps[-1] - stamps[0])
        assert 0.65 * camera.rate_hz <= rate_hz <= 1.35 * camera.rate_hz, (name, rate_hz)
        by_stamp = {key: {time_to_seconds(m.header.stamp): m for m in recorder.since(started)}
                    for key, recorder in recorders.items()}
        common = set(by_stamp["color"]) & set(by_stamp["depth"]) & set(by_stamp["info"])
        assert common, f"{name}: no colour, depth and camera_info with one stamp"
        for stamp in sorted(common)[-3:]:
            image, depth, info = (by_stamp[k][stamp] for k in ("color", "depth", "info"))
            for msg in (image, depth, info):
                assert msg.header.frame_id == camera.optical_frame, msg.header.frame_id
            assert (image.width, image.height) == (info.width, info.height)
            assert (depth.width, depth.height) == (info.width, info.height)
            assert image.encoding == "rgb8" and image.step == 3 * image.width
            assert depth.encoding == "16UC1" and depth.step == 2 * depth.width
            assert len(image.data) == image.step * image.height
            assert len(depth.data) == depth.step * depth.height
            k = np.array(info.k).reshape(3, 3)
            assert k[0, 0] > 0 and k[1, 1] > 0 and k[2, 2] == 1.0
            assert 0 < k[0, 2] < info.width and 0 < k[1, 2] < info.height
            np.testing.assert_allclose(np.array(info.r).reshape(3, 3), np.eye(3))
            np.testing.assert_allclose(np.array(info.p).reshape(3, 4)[:, :3], k)
            assert not np.any(np.array(info.d)), "rectified images: D = 0"


def test_a_capture_where_offered_gives_a_frame_stamped_after_it(driver, cell):
    """Optional: a driver may offer <camera>/capture (std_srvs/Trigger), as triggered 3D
    cameras do; perception then asks for each frame it needs. A call is answered at once and a
    frame stamped no earlier than the call follows within a second."""
    probe = driver.probe
    services = dict(probe.node.get_service_names_and_types())
    offered = [name for name in cell.cameras if f"/{name}/capture" in services]
    if not offered:
        pytest.skip(f"{driver.name} offers no <camera>/capture service (a streaming camera)")
    for name in offered:
        color = Recorder(probe, Image, f"{name}/color/image_raw")
        client = probe.node.create_client(Trigger, f"{name}/capture")
        try:
            time.sleep(0.5)  # the recorder matched
            for _ in range(3):
                asked_s, asked_wall = probe.clock_s, time.monotonic()
                response = probe.call(client, Trigger.Request(), timeout_s=5.0)
                assert response.success, response.message
                assert time.monotonic() - asked_wall < 1.0, "a capture must be answered at once"
                probe.wait_for(lambda r=color, t=asked_s, w=asked_wall: any(
                    time_to_seconds(m.header.stamp) >= t for m in r.since(w)), 1.0,
                    f"a frame of {name} stamped after the capture")
        finally:
            probe.node.destroy_client(client)


def test_clock_is_optional_and_consistent_when_published(driver):
    probe = driver.probe
    if not _driver_infos(probe.node.get_publishers_info_by_topic("/clock"), probe):
        pytest.skip(f"{driver.name} publishes no /clock: stamps are its system time")
    clock = Recorder(probe, Clock, "/clock")
    probe.wait_for(lambda: len(clock.since(0.0)) > 10, 10.0, "/clock messages")
    times = [time_to_seconds(m.clock) for m in clock.since(0.0)]
    assert np.all(np.diff(times) >= 0), "/clock went backwards"
    state_s = probe.clock_s  # the latest joint-state stamp
    assert abs(state_s - times[-1]) < 0.2, (state_s, times[-1])
