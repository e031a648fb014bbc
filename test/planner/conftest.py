"""Start the real sim_bridge_node and planner_node as processes, and a probe beside them."""

from __future__ import annotations

import contextlib
import itertools
import threading
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseArray
from graph_probe import GraphProbe
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from cell_core.msg_to_numpy import stamp_key
from cell_core.numpy_to_msg import joint_trajectory_msg, seconds_to_time
from cell_launcher.processes import NodeProcesses

REQUESTS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
TEST_PLANNER = {"library_grid_points": 1, "rrt_star_budget_s": 0.5, "online_budget_s": 1.0}


class PlannerProbe:
    """Sends planner requests and collects their answers by request id."""

    def __init__(self, probe: GraphProbe):
        self.probe = probe
        node = probe.node
        self.answers: dict[str, dict] = {}
        self.library: dict | None = None
        self._lock = threading.Lock()
        self.joint_pub = node.create_publisher(JointTrajectory, "planner/joint_request",
                                               REQUESTS)
        self.waypoints_pub = node.create_publisher(PoseArray, "planner/cartesian_request",
                                                   REQUESTS)
        self.start_pub = node.create_publisher(JointState, "planner/cartesian_request/start",
                                               REQUESTS)
        node.create_subscription(JointTrajectory, "planner/trajectory", self._on_trajectory,
                                 REQUESTS)
        node.create_subscription(DiagnosticStatus, "planner/status", self._on_status, REQUESTS)
        node.create_subscription(DiagnosticStatus, "planner/library", self._on_library, LATCHED)
        self._bins_pub = node.create_publisher(MarkerArray, "perception/bins", LATCHED)

    def publish_bins(self, poses: dict, cell) -> None:
        """As perception_node does: its markers of measured bins, latched."""
        from perception_node.bin_detection import BinEstimate
        from perception_node.node import _bin_marker

        msg = MarkerArray()
        msg.markers = [_bin_marker(name, BinEstimate(name, pose, 500, 0.001), cell.bins[name],
                                   index, seconds_to_time(1.0), cell.world_frame)
                       for index, (name, pose) in enumerate(poses.items())]
        self._bins_pub.publish(msg)

    key = staticmethod(stamp_key)

    def _entry(self, key):
        return self.answers.setdefault(key, {})

    def _on_trajectory(self, msg):
        with self._lock:
            self._entry(self.key(msg.header.stamp))["trajectory"] = msg

    def _on_status(self, msg):
        with self._lock:
            self._entry(msg.hardware_id)["status"] = {v.key: v.value for v in msg.values}

    def _on_library(self, msg):
        with self._lock:
            self.library = {v.key: v.value for v in msg.values}

    def wait_ready(self, timeout_s: float = 120.0) -> dict:
        self.probe.wait_for(lambda: self.library is not None, timeout_s, "planner/library")
        self.probe.wait_for(lambda: self.joint_pub.get_subscription_count() > 0
                            and self.start_pub.get_subscription_count() > 0
                            and self.waypoints_pub.get_subscription_count() > 0, 30.0,
                            "the planner's request subscriptions")
        return self.library

    def wait_for_current_state(self, joint_names, timeout_s: float = 30.0) -> None:
        """Until the planner answers a ``start=current`` request from its own /joint_states
        (its library may be ready before its subscription has matched the driver's publisher):
        small requests from the probe's latest state, until one is not refused for want of
        joint states."""
        deadline = time.monotonic() + timeout_s
        for k in itertools.count(1):
            q = np.asarray(self.probe.last_joint_state()[1], dtype=float)
            msg = joint_trajectory_msg(joint_names, [0.0, 1.0], [q, q + 0.02],
                                       [np.zeros(len(q)), np.zeros(len(q))])
            msg.header.stamp = seconds_to_time(500.0 + k * 1e-3)  # below Requests' stamps
            self.joint_pub.publish(msg)
            status = self.answer(self.key(msg.header.stamp))["status"]
            if "no /joint_states arrived" not in status.get("reason", ""):
                return
            if time.monotonic() > deadline:
                raise TimeoutError(f"the planner had no /joint_states after {timeout_s} s: "
                                   f"{status['reason']}")
            time.sleep(0.2)

    def answer(self, key: str, timeout_s: float = 30.0) -> dict:
        def done():
            with self._lock:
                entry = self.answers.get(key, {})
                status = entry.get("status")
                return status is not None and (status["result"] != "ok" or "trajectory" in entry)
        self.probe.wait_for(done, timeout_s, f"the planner's answer to {key}")
        with self._lock:
            return self.answers[key]


@contextlib.contextmanager
def running_cell(ros_context, domain_id, tmp_path, cache_dir, cell, sim=True,
                 planner_params=None, bins=None):
    """``bins``: bin poses the probe publishes as perception would, before the planner is
    waited for (it waits for them with ``bins_from_perception``)."""
    joint_names = cell.arm.joint_names
    with NodeProcesses(domain_id, log_dir=str(tmp_path)) as processes:
        nodes = {}
        if sim:
            nodes["sim"] = processes.start_node("sim_bridge_node", parameters={
                "real_time_factor": 0.0, "cameras_enabled": False, "randomize_bins": False,
                "object_count": 0})
        nodes["planner"] = processes.start_node("planner_node", parameters={
            "cache_dir": str(cache_dir), **TEST_PLANNER, **(planner_params or {})})
        probe = GraphProbe(ros_context, "planner_test_probe")
        planner = PlannerProbe(probe)
        if bins is not None:
            planner.publish_bins(bins, cell)
        try:
            try:
                if sim:
                    probe.wait_for_graph(timeout_s=60.0)
                    probe.wait_for_trajectory_path()
                planner.wait_ready()
                if sim:
                    planner.wait_for_current_state(joint_names)
            except TimeoutError as error:
                logs = "\n".join(f"--- {n}:\n{p.output()[-3000:]}" for n, p in nodes.items())
                raise AssertionError(f"{error}\n{logs}") from error
            yield probe, planner, nodes
        finally:
            probe.close()
    for name, process in nodes.items():
        assert not process.alive(), f"{name} still running"


@pytest.fixture
def cell_factory(ros_context, domain_id, tmp_path, robot_description_ok, cell):
    def start(cache_dir, **kwargs):
        return running_cell(ros_context, domain_id, tmp_path, cache_dir, cell, **kwargs)
    return start

