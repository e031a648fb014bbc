"""joint_trajectory and arm_controller without ROS: spline limits, stop, replacement."""

from __future__ import annotations

import numpy as np
import pytest
from motion import min_jerk

from cell_core.arm_controller import ArmController, ControllerState
from cell_core.joint_trajectory import (
    JointLimits,
    RejectionReason,
    TrajectoryRejected,
    stop_spline,
    validate_trajectory,
)
from cell_core.trajectory_command import TrajectoryCommand, TrajectoryPointCommand

NAMES = ("a", "b")
LIMITS = JointLimits(NAMES, np.array([-2.0, -2.0]), np.array([2.0, 2.0]), np.array([1.0, 1.0]),
                     np.array([10.0, 10.0]))


def command(times, positions, velocities, accelerations=None, stamp_s=0.0, names=NAMES):
    points = []
    for k, t in enumerate(times):
        acc = accelerations[k] if accelerations is not None else []
        points.append(TrajectoryPointCommand(t, np.asarray(positions[k], float),
                                             np.asarray(velocities[k], float),
                                             np.asarray(acc, float)))
    return TrajectoryCommand(stamp_s, tuple(names), tuple(points))


def min_jerk_command(delta, duration_s):
    t, p, v, a = min_jerk([0.0, 0.0], [delta, -delta], duration_s)
    return command(t, p, v, a)


def test_spline_reproduces_points_and_reorders_joints():
    t, p, v, a = min_jerk([0.0, 0.0], [0.5, -0.3], 2.0)
    swapped = command(t, p[:, ::-1], v[:, ::-1], a[:, ::-1], names=("b", "a"))
    spline = validate_trajectory(swapped, LIMITS, np.zeros(2), np.zeros(2), now_s=1.0)
    np.testing.assert_allclose(spline.final_positions, [0.5, -0.3], atol=1e-12)
    positions, _ = spline.sample(2.0)  # half way: min-jerk is at half the distance
    np.testing.assert_allclose(positions, [0.25, -0.15], atol=1e-9)
    assert spline.end_time_s == pytest.approx(3.0)


@pytest.mark.parametrize("scale, ok", [(0.95, True), (1.05, False)])
def test_velocity_limit_is_checked_on_the_spline(scale, ok):
    duration_s = 1.875 * 1.0 / (scale * 1.0)
    cmd = min_jerk_command(1.0, duration_s)
    if ok:
        validate_trajectory(cmd, LIMITS, np.zeros(2), np.zeros(2), 0.0)
    else:
        with pytest.raises(TrajectoryRejected) as caught:
            validate_trajectory(cmd, LIMITS, np.zeros(2), np.zeros(2), 0.0)
        assert caught.value.reason is RejectionReason.VELOCITY_LIMIT


def test_acceleration_between_points_is_what_the_spline_implies():
    # Two points at legal speeds, 0.1 s apart, velocity 0 -> 0.9 rad/s -> 0: a ~ 18 rad/s^2.
    cmd = command([0.0, 0.1, 0.2], [[0, 0], [0.05, 0], [0.1, 0]], [[0, 0], [0.9, 0], [0, 0]])
    with pytest.raises(TrajectoryRejected) as caught:
        validate_trajectory(cmd, LIMITS, np.zeros(2), np.zeros(2), 0.0)
    assert caught.value.reason is RejectionReason.ACCELERATION_LIMIT


def test_stop_spline_is_path_keeping_and_at_the_acceleration_limit():
    spline = stop_spline(np.zeros(2), np.array([1.0, 0.5]), np.array([10.0, 10.0]), now_s=0.0)
    assert spline.duration_s == pytest.approx(0.1)
    positions, velocities = spline.sample(0.05)
    np.testing.assert_allclose(velocities, [0.5, 0.25], atol=1e-9)
    np.testing.assert_allclose(positions[0] / positions[1], 2.0)
    np.testing.assert_allclose(spline.sample(0.2)[1], [0.0, 0.0], atol=1e-12)


def test_controller_replaces_running_trajectory_and_estop_blocks_new_ones():
    controller = ArmController(LIMITS, np.zeros(2))
    controller.submit(min_jerk_command(1.0, 3.0), np.zeros(2), now_s=0.0)
    assert controller.state(1.0) is ControllerState.EXECUTING
    positions, velocities = controller.setpoint(1.5)
    # Continue from the current setpoint and velocity to a stop 0.8 rad further, in 2 s.
    replacement = command([0.0, 2.0], [positions, positions + [0.8, -0.8]],
                          [velocities, [0.0, 0.0]])
    spline = controller.submit(replacement, positions, now_s=1.5)
    np.testing.assert_allclose(spline.final_positions, positions + [0.8, -0.8])
    assert controller.accepted_count == 2
    controller.set_estop(True, now_s=2.0)
    assert controller.state(2.0) is ControllerState.STOPPING
    assert controller.state(3.0) is ControllerState.ESTOPPED
    with pytest.raises(TrajectoryRejected) as caught:
        controller.submit(min_jerk_command(0.1, 1.0), controller.setpoint(3.0)[0], now_s=3.0)
    assert caught.value.reason is RejectionReason.ESTOP_ACTIVE
    held = controller.setpoint(3.0)[0]
    controller.set_estop(False, now_s=3.5)
    np.testing.assert_allclose(controller.setpoint(10.0)[0], held)  # never resumes
