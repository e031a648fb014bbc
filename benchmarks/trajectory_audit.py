"""An independent check of trajectories: used by ./cell bench planner and the planner tests.

Evaluation only, and deliberately not the planner's code path: the simulator's geometry built
in a PyBullet client of its own and checked at zero distance (no padding, its own
allowed-collision rule), and the limits on the spline the driver executes.
"""

from __future__ import annotations

import itertools

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

from cell_core.cell_bodies import create_bin, create_table, link_index_by_name, load_arm

CHECK_PERIOD_S = 0.004  # <= 1 cm of tool travel and <= 0.01 rad per joint at the limits


class IndependentChecker:
    """The simulator's geometry in a client of its own, checked at zero distance: not
    the planner's padding, allowed-collision matrix or code path."""

    def __init__(self, cell):
        self.cell = cell
        self.client = BulletClient(connection_mode=pybullet.DIRECT)
        bodies = load_arm(self.client, cell.arm)
        self.arm, self.joints = bodies.body_id, bodies.joint_indices
        self.obstacles = [create_table(self.client, cell.table)] + [
            create_bin(self.client, b.nominal, b.wall_thickness_m, b.floor_thickness_m)
            for b in cell.bins.values()]
        self.table = self.obstacles[0]
        count = self.client.getNumJoints(self.arm)
        parents = {i: self.client.getJointInfo(self.arm, i)[16] for i in range(count)}
        flange = link_index_by_name(self.client, self.arm)[cell.arm.flange_link]
        rigid = {flange} | {i for i in range(count) if i > flange}  # link 7 and the tool
        self.set(cell.arm.home_positions_rad)
        self.pairs = [(a, b) for a, b in itertools.combinations(range(-1, count), 2)
                      if parents.get(b) != a and parents.get(a) != b
                      and not (a in rigid and b in rigid)
                      and not self.client.getClosestPoints(self.arm, self.arm, 0.0, a, b)]

    def set(self, q):
        for index, value in zip(self.joints, q, strict=True):
            self.client.resetJointState(self.arm, index, float(value))

    def collision(self, q) -> str | None:
        self.set(q)
        for body in self.obstacles:
            for point in self.client.getClosestPoints(self.arm, body, 0.0):
                if body == self.table and point[3] == -1:
                    continue  # the base stands on the table
                if point[8] < 0.0:
                    return f"link {point[3]} penetrates body {body} by {-point[8]:.4f} m"
        for a, b in self.pairs:
            for point in self.client.getClosestPoints(self.arm, self.arm, 0.0, a, b):
                if point[8] < 0.0:
                    return f"links {a} and {b} penetrate by {-point[8]:.4f} m"
        return None


def first_violation(spline, duration_s: float, lower_rad, upper_rad, velocity_rad_s,
                    acceleration_rad_s2, checker: IndependentChecker) -> str | None:
    """What is wrong with the executed ``spline`` sampled every CHECK_PERIOD_S: a joint,
    velocity or acceleration limit, or a collision; None when nothing is."""
    times = np.arange(0.0, duration_s, CHECK_PERIOD_S).tolist() + [duration_s]
    positions = spline(times)
    if np.any(positions < lower_rad - 1e-9) or np.any(positions > upper_rad + 1e-9):
        return "a joint position limit"
    if np.any(np.abs(spline.derivative(1)(times)) > velocity_rad_s * (1 + 1e-6)):
        return "a velocity limit"
    if np.any(np.abs(spline.derivative(2)(times)) > acceleration_rad_s2 * (1 + 1e-6)):
        return "an acceleration limit"
    for t, q in zip(times, positions, strict=True):
        hit = checker.collision(q)
        if hit:
            return f"collision at t={t:.3f} s: {hit}"
    return None
