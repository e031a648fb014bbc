"""Test-side motion helpers: minimum-jerk joint trajectories and pybullet IK for tool poses.

The planner is not used here on purpose: these tests check the driver, so their motions are
built independently, from the same cell description.
"""

from __future__ import annotations

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

from cell_core.numpy_to_msg import joint_trajectory_msg
from cell_core.poses import matrix_from_xyz_quat
from cell_core.robot_model import tool_link_names, write_arm_with_tool_urdf

MIN_JERK_PEAK_VELOCITY = 1.875  # x (delta / T)
MIN_JERK_PEAK_ACCELERATION = 5.7735  # x (delta / T^2)


def min_jerk(q0, q1, duration_s: float, count: int = 30):
    """Times (N,), positions, velocities, accelerations (N, J) of a minimum-jerk move."""
    q0, q1 = np.asarray(q0, float), np.asarray(q1, float)
    t = np.linspace(0.0, duration_s, count)
    s = t / duration_s
    delta = q1 - q0
    position = q0 + delta * (10 * s**3 - 15 * s**4 + 6 * s**5)[:, None]
    velocity = delta * ((30 * s**2 - 60 * s**3 + 30 * s**4) / duration_s)[:, None]
    acceleration = delta * ((60 * s - 180 * s**2 + 120 * s**3) / duration_s**2)[:, None]
    return t, position, velocity, acceleration


def min_jerk_duration(q0, q1, velocity_limits, acceleration_limits, fraction: float = 0.5):
    delta = np.abs(np.asarray(q1, float) - np.asarray(q0, float))
    by_velocity = MIN_JERK_PEAK_VELOCITY * delta / (fraction * np.asarray(velocity_limits))
    by_acceleration = np.sqrt(MIN_JERK_PEAK_ACCELERATION * delta
                              / (fraction * np.asarray(acceleration_limits)))
    return float(max(by_velocity.max(), by_acceleration.max(), 0.2))


def move_msg(arm, q0, q1, fraction: float = 0.5, duration_s: float | None = None):
    duration_s = duration_s or min_jerk_duration(
        q0, q1, arm.velocity_limits_rad_s, arm.acceleration_limits_rad_s2, fraction)
    t, p, v, a = min_jerk(q0, q1, duration_s)
    return joint_trajectory_msg(arm.joint_names, t, p, v, a), duration_s


class TestKinematics:
    """IK and FK on a private DIRECT client with the same arm-and-tool URDF as the simulator."""

    __test__ = False

    def __init__(self, arm):
        self.arm = arm
        self.client = BulletClient(pybullet.DIRECT)
        base = arm.base_pose.matrix
        self.body = self.client.loadURDF(write_arm_with_tool_urdf(arm), base[:3, 3].tolist(),
                                         useFixedBase=True)
        names = {}
        for j in range(self.client.getNumJoints(self.body)):
            info = self.client.getJointInfo(self.body, j)
            names[info[1].decode()] = j
            names[info[12].decode()] = j
        self.joints = [names[n] for n in arm.joint_names]
        self.tool = names[tool_link_names(arm)["tool"]]
        self.lower = [self.client.getJointInfo(self.body, j)[8] for j in self.joints]
        self.upper = [self.client.getJointInfo(self.body, j)[9] for j in self.joints]

    def fk(self, q) -> np.ndarray:
        for j, value in zip(self.joints, q, strict=True):
            self.client.resetJointState(self.body, j, float(value))
        state = self.client.getLinkState(self.body, self.tool, computeForwardKinematics=1)
        return matrix_from_xyz_quat(state[4], state[5])

    def ik(self, position, quat_xyzw, seed_q, tolerance_m: float = 5e-4) -> np.ndarray:
        """pybullet's IK without limits, then each joint wrapped by 2 pi into its limits."""
        for j, value in zip(self.joints, seed_q, strict=True):
            self.client.resetJointState(self.body, j, float(value))
        solution = self.client.calculateInverseKinematics(
            self.body, self.tool, list(position), list(quat_xyzw), maxNumIterations=500,
            residualThreshold=1e-7)
        q = np.array(solution[: len(self.joints)])
        lower, upper = np.array(self.lower), np.array(self.upper)
        q = np.where(q > upper, q - 2 * np.pi, q)
        q = np.where(q < lower, q + 2 * np.pi, q)
        ok = np.all(q >= lower) and np.all(q <= upper)
        error = np.linalg.norm(self.fk(q)[:3, 3] - np.asarray(position))
        if not ok or error > tolerance_m:
            raise AssertionError(f"test IK found no solution for {position}: {q}, {error} m")
        return q
