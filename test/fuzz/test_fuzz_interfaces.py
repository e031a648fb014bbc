"""Issue 6, property-based fuzzing (hypothesis) of the cell's input interfaces with malformed
messages: wrong sizes, encodings and names, NaN, infinities, huge values, empty arrays.

- The trajectory topic: what a driver (sim_bridge_node and mock_driver_node share the
  controller) does with a ``trajectory_msgs/JointTrajectory``: the conversion, then
  ``ArmController.submit``. Only a ``TrajectoryRejected`` may come out, and whatever is accepted
  is commanded within the joint position and velocity limits at every instant (sampled far
  more densely than the validator samples).
- The camera topics: what perception_node does with ``sensor_msgs/Image`` and ``CameraInfo``:
  the conversions, then a detection. Only the cell's own errors (a clear status) may come
  out, and no pick is ever computed from non-finite data.

The messages are the real ROS message classes, filled field by field as a publisher would.
CELL_FUZZ_CASES (default 10000) sets the cases per interface. The suction service and the same
kinds of messages over DDS, against the running nodes, are in test_fuzz_over_dds.py.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import CameraInfo, Image
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from cell_core.arm_controller import ArmController, joint_limits_for
from cell_core.errors import CellError
from cell_core.joint_trajectory import TrajectoryRejected
from cell_core.msg_to_numpy import (
    camera_matrix_from_info,
    depth_image_to_metres,
    image_to_array,
    trajectory_command_from_msg,
)

CASES = int(os.environ.get("CELL_FUZZ_CASES", "10000"))
FUZZ = settings(max_examples=CASES, deadline=None, derandomize=True, database=None,
                suppress_health_check=list(HealthCheck))
INT32 = st.integers(-(2**31), 2**31 - 1)
UINT32 = st.integers(0, 2**32 - 1)
ANY_FLOAT = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                      st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324, np.nan, np.inf]))


@pytest.fixture(scope="module")
def limits(cell):
    return joint_limits_for(cell)


def _names(draw, correct: list[str]) -> list[str]:
    kind = draw(st.sampled_from(["right", "right", "right", "shuffled", "missing", "extra",
                                 "duplicate", "garbage", "empty"]))
    if kind == "right":
        return list(correct)
    if kind == "shuffled":
        return draw(st.permutations(correct))
    if kind == "missing":
        return correct[:draw(st.integers(0, len(correct) - 1))]
    if kind == "extra":
        return correct + [draw(st.text(max_size=12))]
    if kind == "duplicate":
        return correct[:-1] + [correct[0]]
    if kind == "garbage":
        return draw(st.lists(st.text(max_size=12), max_size=9))
    return []


@st.composite
def trajectories(draw, names: list[str], start_rad: np.ndarray):
    """A JointTrajectory, from plausible (small moves from the start, at rest at the end:
    some are accepted) to malformed in every field."""
    msg = JointTrajectory()
    plausible = draw(st.booleans())
    msg.joint_names = list(names) if plausible and draw(st.integers(0, 4)) else \
        _names(draw, names)
    if not plausible and draw(st.booleans()):
        msg.header.stamp.sec, msg.header.stamp.nanosec = draw(INT32), draw(UINT32)
    count = draw(st.integers(0, 5))
    time_s = 0.0 if draw(st.booleans()) else draw(st.floats(0.0, 0.5))
    q = start_rad.copy()
    for index in range(count):
        point = JointTrajectoryPoint()
        size = len(names) if draw(st.integers(0, 9)) else draw(st.integers(0, 10))
        if plausible:
            if index or time_s:  # a first point at t = 0 is where the arm stands
                q = q + np.array(draw(st.lists(st.floats(-0.15, 0.15), min_size=len(q),
                                               max_size=len(q))))
                time_s += draw(st.floats(0.05, 2.0)) if index else 0.0
            positions = list(q[:size]) + [0.0] * max(0, size - len(q))
            last = index == count - 1
            velocities = [0.0] * size if last or draw(st.booleans()) else \
                draw(st.lists(st.floats(-0.5, 0.5), min_size=size, max_size=size))
            seconds = time_s
        else:
            positions = draw(st.lists(ANY_FLOAT, min_size=size, max_size=size))
            velocities = draw(st.lists(ANY_FLOAT, max_size=10))
            seconds = None
        point.positions = [float(p) for p in positions]
        point.velocities = [float(v) for v in velocities]
        if draw(st.integers(0, 3)) == 0:
            point.accelerations = [float(a) for a in draw(st.lists(
                st.floats(-5.0, 5.0) if plausible else ANY_FLOAT, max_size=10))]
        if seconds is None:
            point.time_from_start.sec, point.time_from_start.nanosec = draw(INT32), \
                draw(st.integers(0, 999_999_999))
        else:
            point.time_from_start.sec = int(seconds)
            point.time_from_start.nanosec = int(round((seconds - int(seconds)) * 1e9)) % \
                1_000_000_000
        msg.points.append(point)
    return msg


def test_trajectory_topic_fuzz_only_rejects_and_never_commands_beyond_the_limits(cell, limits):
    names = list(limits.joint_names)
    home = np.array(cell.arm.home_positions_rad, dtype=float)
    outcomes = {"accepted": 0, "rejected": 0}

    @FUZZ
    @given(trajectories(names, home), st.floats(0.0, 100.0))
    def case(msg, now_s):
        controller = ArmController(limits, home)
        command = trajectory_command_from_msg(msg)
        try:
            spline = controller.submit(command, home, now_s)
        except TrajectoryRejected:
            outcomes["rejected"] += 1
            return
        outcomes["accepted"] += 1
        lower, upper = limits.lower_rad, limits.upper_rad
        slack = 1e-6 * np.maximum(np.abs(lower), np.abs(upper))
        for t in np.linspace(now_s, spline.end_time_s + 0.1, 200):
            positions, velocities = controller.setpoint(t)
            assert np.all(np.isfinite(positions)) and np.all(np.isfinite(velocities)), t
            assert np.all(positions >= lower - slack) and np.all(positions <= upper + slack), \
                (t, positions.tolist())
            assert np.all(np.abs(velocities) <= limits.velocity_rad_s * (1 + 1e-3)), \
                (t, velocities.tolist(), limits.velocity_rad_s.tolist())

    case()
    print(f"trajectory fuzz: {outcomes}")
    # Both sides were exercised: the limits were checked on real accepted motions.
    assert outcomes["accepted"] >= CASES // 50 and outcomes["rejected"] >= CASES // 2, outcomes


ENCODINGS = ["rgb8", "bgr8", "mono8", "16UC1", "mono16", "32FC1", "rgba8", "", "8UC3",
             "yuv422", "64FC1"]
BYTES_PER_PIXEL = {"rgb8": 3, "bgr8": 3, "mono8": 1, "16UC1": 2, "mono16": 2, "32FC1": 4}


def _image(draw, width: int, height: int, encoding: str, content) -> Image:
    msg = Image()
    msg.width, msg.height, msg.encoding = width, height, encoding
    msg.is_bigendian = draw(st.integers(0, 9)) == 0
    item = BYTES_PER_PIXEL.get(encoding, 1)
    msg.step = width * item if draw(st.integers(0, 5)) else draw(st.integers(0, 4 * width + 8))
    size = msg.step * height if draw(st.integers(0, 5)) else draw(st.integers(0, 64))
    data = content(size)
    msg.data = data[:size] + bytes(max(0, size - len(data)))
    return msg


@st.composite
def camera_frames(draw, base):
    """(info, color, depth) messages for the source camera. Mostly small images with
    malformed sizes, encodings, steps and data; some full-size frames of a real scene with
    NaN patches, zeros, infinities and huge depths."""
    rgb0, depth0, k0 = base
    info = CameraInfo()
    full = draw(st.integers(0, 39)) == 0
    height, width = depth0.shape if full else (draw(st.integers(0, 12)),
                                               draw(st.integers(0, 12)))
    info.width, info.height = (width, height) if draw(st.integers(0, 5)) else (
        draw(UINT32), draw(UINT32))
    k = k0.ravel().copy() if full or draw(st.booleans()) else np.array(
        draw(st.lists(ANY_FLOAT, min_size=9, max_size=9)))
    if draw(st.integers(0, 4)) == 0:
        k[draw(st.integers(0, 8))] = draw(ANY_FLOAT)
    info.k = [float(v) for v in k]
    if full:
        depth = depth0.astype(np.float32).copy()
        for _ in range(draw(st.integers(0, 4))):
            r, c = draw(st.integers(0, height - 1)), draw(st.integers(0, width - 1))
            size = draw(st.integers(1, 120))
            depth[r:r + size, c:c + size] = draw(st.sampled_from(
                [np.nan, np.inf, -np.inf, 0.0, 65.535, 1e30, -1.0]))
        encoding = draw(st.sampled_from(["32FC1", "16UC1"]))
        depth_bytes = depth.tobytes() if encoding == "32FC1" else np.nan_to_num(
            depth * 1000.0, nan=0.0, posinf=65535.0, neginf=0.0).clip(0, 65535).astype(
            np.uint16).tobytes()
        color = _image(draw, width, height, draw(st.sampled_from(["rgb8", "rgb8", "bgr8"])),
                       lambda n: rgb0.tobytes())
        depth_msg = _image(draw, width, height, encoding, lambda n: depth_bytes)
    else:
        color = _image(draw, width, height, draw(st.sampled_from(ENCODINGS)),
                       lambda n: draw(st.binary(min_size=0, max_size=min(n, 512))))
        depth_msg = _image(draw, width, height, draw(st.sampled_from(ENCODINGS)),
                           lambda n: draw(st.binary(min_size=0, max_size=min(n, 512))))
    return info, color, depth_msg


@pytest.fixture(scope="module")
def real_frame(cell):
    """An analytic frame of the source bin with a box in it (the perception tests' renderer)."""
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir, "perception"))
    from synthetic_scene import bin_boxes, object_box, render, table_box

    from cell_core.description import BinPose
    from cell_core.poses import transform_points

    camera = cell.cameras["source_camera"]
    nominal = cell.bins["source"].nominal

    bin_pose = BinPose(nominal.center_xy_m, nominal.yaw_rad, nominal.inner_size_m)
    z0 = cell.bins["source"].floor_thickness_m
    centre = transform_points(bin_pose.matrix, np.array([[0.0, 0.0, z0 + 0.03]]))[0]
    boxes = [table_box(cell)] + bin_boxes(cell, "source", bin_pose) + [
        object_box(cell.objects["tea_box"], centre, (0.0, 0.0, nominal.yaw_rad))]
    rgb, depth = render(camera, boxes, 0.001)
    return rgb, depth, camera.camera_matrix


def test_camera_topics_fuzz_gives_clear_errors_and_no_pick_from_bad_data(cell, real_frame):
    from perception_node.detector import detect_bin_contents

    outcomes = {"refused": 0, "detected": 0, "picks": 0}

    @FUZZ
    @given(camera_frames(real_frame))
    def case(frame):
        info, color, depth = frame
        try:
            k = camera_matrix_from_info(info)
            rgb = image_to_array(color)
            depth_m = depth_image_to_metres(depth)
            detection = detect_bin_contents(cell, "source_camera", rgb, depth_m, k,
                                            (int(info.width), int(info.height)))
        except CellError:  # a clear status for the request; nothing published as a pick
            outcomes["refused"] += 1
            return
        outcomes["detected"] += 1
        outcomes["picks"] += len(detection.picks)
        for pick in detection.picks:
            assert np.all(np.isfinite(pick.tool_pose_world)), pick.tool_pose_world

    case()
    print(f"camera fuzz: {outcomes}")
    assert outcomes["refused"] >= CASES // 2 and outcomes["detected"] >= 1, outcomes
