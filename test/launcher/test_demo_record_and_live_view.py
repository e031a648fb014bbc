"""One short ./cell demo run with --record and --foxglove.

--record: the run's topics in an MCAP file as rosbag2 writes it, read back with the mcap reader
and decoded from the schemas in the file alone (mcap_ros2), the counts checked against what the
run reported. --foxglove: a WebSocket client connected during the run receives the advertised
channels and their messages (protobuf decoded through the advertised descriptors)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading

import pytest
import yaml
from foxglove_client import FoxgloveCapture
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from cell_launcher.processes import REPO_ROOT, node_environment

IMAGE_RATE_HZ = 0.5  # under the cameras' streamed 1 Hz, so thinning shows
CAMERAS = ("source_camera", "target_camera")
REQUIRED = ("/joint_states", "/clock", "/arm_controller/joint_trajectory", "/gripper/vacuum",
            "/task/report", "/task/status", "/perception/picks", "/perception/bins",
            "/planner/trajectory", "/diagnostics",
            *(f"/{c}/{s}" for c in CAMERAS for s in ("color/image_raw", "color/camera_info",
                                                     "aligned_depth_to_color/image_raw")))


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory, domain_id, robot_description_ok):
    out = tmp_path_factory.mktemp("recorded_run")
    port = _free_port()
    demo = subprocess.Popen(
        [sys.executable, "-m", "cell_launcher.demo", "--seed", "3", "--objects", "2",
         "--rtf", "0", "--out", str(out), "--record",
         "--record-image-rate-hz", str(IMAGE_RATE_HZ), "--foxglove", "--foxglove-port",
         str(port),
         "-p", "planner_node.library_grid_points:=1", "-p", "planner_node.rrt_star_budget_s:=0.5",
         "-p", f"planner_node.cache_dir:={out / 'cache'}"],
        cwd=REPO_ROOT, env=node_environment(domain_id), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, start_new_session=True)
    capture = FoxgloveCapture()
    client = threading.Thread(target=capture.run, args=(f"ws://127.0.0.1:{port}", 500.0))
    client.start()
    try:
        output, _ = demo.communicate(timeout=600)
    finally:
        if demo.poll() is None:  # the demo and every process it started: Ctrl-C, then kill
            os.killpg(demo.pid, signal.SIGINT)
            try:
                demo.wait(timeout=30)
            except subprocess.TimeoutExpired:
                pass
            try:
                os.killpg(demo.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            demo.wait()
        client.join(timeout=30.0)
    assert demo.returncode == 0, output[-4000:]
    assert capture.error is None, repr(capture.error)
    with open(out / "report.json", encoding="utf-8") as stream:
        report = json.load(stream)
    messages: dict[str, list] = {}
    with open(out / "cell.mcap", "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        header, summary = reader.get_header(), reader.get_summary()
        for _, channel, message, decoded in reader.iter_decoded_messages():
            messages.setdefault(channel.topic, []).append((message, decoded))
    return {"header": header, "summary": summary, "messages": messages, "report": report,
            "live": capture}


@pytest.fixture(scope="module")
def recorded_run(demo_run):
    return demo_run["header"], demo_run["summary"], demo_run["messages"], demo_run["report"]


def test_file_is_a_ros2_mcap_with_schemas_and_qos(recorded_run):
    header, summary, messages, _ = recorded_run
    assert header.profile == "ros2"
    for channel_id, channel in summary.channels.items():
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == "cdr" and schema.encoding == "ros2msg", channel.topic
        assert schema.name.count("/msg/") == 1, schema.name
        profiles = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert profiles and {"reliability", "durability", "depth"} <= set(profiles[0])
        # The summary's counts (what ros2 bag info prints) are the messages in the file.
        counted = summary.statistics.channel_message_counts.get(channel_id, 0)
        assert counted == len(messages.get(channel.topic, [])), channel.topic
    missing = [t for t in REQUIRED if not messages.get(t)]
    assert not missing, (missing, sorted(messages))


def test_decoded_messages_match_the_run(recorded_run, cell):
    _, _, messages, report = recorded_run
    (_, task_report), = messages["/task/report"]
    recorded = json.loads(task_report.data)
    # The report on the wire is the one the demo wrote (how many were transferred is the
    # end-to-end test's business, not the recording's).
    assert recorded["transferred"] == report["objects_transferred"] >= 1
    assert recorded["attempts"] == report["attempts"]
    # One trajectory on the driver's topic per motion the task reports.
    assert len(messages["/arm_controller/joint_trajectory"]) == len(report["motion"])
    for _, joint_state in messages["/joint_states"][::50]:
        assert list(joint_state.name) == list(cell.arm.joint_names)
        assert len(joint_state.position) == len(cell.arm.joint_names)
    stamps = [m.log_time for m, _ in messages["/joint_states"]]
    assert stamps == sorted(stamps)


def test_camera_images_are_whole_and_kept_at_the_reduced_rate(recorded_run):
    _, _, messages, _ = recorded_run
    for camera in CAMERAS:
        _, info = messages[f"/{camera}/color/camera_info"][-1]
        for stream in ("color/image_raw", "aligned_depth_to_color/image_raw"):
            images = messages[f"/{camera}/{stream}"]
            for _, image in images:
                assert (image.width, image.height) == (info.width, info.height)
                assert len(image.data) == image.step * image.height
            times_s = [m.log_time * 1e-9 for m, _ in images]
            span_s = times_s[-1] - times_s[0]
            assert len(images) <= span_s * IMAGE_RATE_HZ + 2, (camera, stream, len(images))
            # camera_info is not thinned: it came at the camera's full rate.
            assert len(messages[f"/{camera}/color/camera_info"]) > 1.5 * len(images)


def test_live_view_advertises_and_sends_cameras_scene_and_metrics(demo_run, cell):
    live = demo_run["live"]
    assert live.server_info is not None
    expected = {"/scene", "/metrics", *(f"/{c}/{k}" for c in CAMERAS for k in ("color",
                                                                             "overlay"))}
    assert expected <= set(live.channels), sorted(live.channels)
    for topic in ("/scene", "/metrics", *(f"/{c}/color" for c in CAMERAS),
                  "/source_camera/overlay"):
        assert live.counts.get(topic, 0) > 0, (topic, live.counts)
    for camera in CAMERAS:
        description = cell.cameras[camera]
        for image in live.decoded[f"/{camera}/color"]:
            assert (image.width, image.height) == (description.width_px, description.height_px)
            assert len(image.data) == image.step * image.height
    metrics = live.decoded["/metrics"][-1]
    assert {"phase", "transferred", "level"} <= set(metrics), metrics


def test_live_scene_shows_robot_bins_and_paths_where_they_are(demo_run, cell):
    scene = demo_run["live"].decoded["/scene"][-1]
    entities = {entity.id: entity for entity in scene.entities}
    assert scene.deletions, "each update replaces the whole scene"
    (robot,) = entities["robot"].lines
    assert len(robot.points) == cell.arm.dof + 2
    assert "executed_tool_path" in entities and "planned_tool_path" in entities, sorted(entities)
    bins = [e for i, e in entities.items() if i.startswith("perception/bins/")]
    assert bins, sorted(entities)
    nominal = [b.nominal.center_xy_m for b in cell.bins.values()]
    reach = max(max(b.randomize_center_xy_m) for b in cell.bins.values()) + 0.05
    for entity in bins:
        for cube in entity.cubes:
            xy = (cube.pose.position.x, cube.pose.position.y)
            assert min(max(abs(xy[0] - n[0]), abs(xy[1] - n[1])) for n in nominal) < reach, xy
