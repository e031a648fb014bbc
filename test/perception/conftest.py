"""Start perception_node (and sim_bridge_node where a test needs the simulated cell) as real
processes, with a probe that sends detection requests and collects the answers."""

from __future__ import annotations

import contextlib

import pytest
from graph_probe import GraphProbe
from perception_probe import PerceptionProbe
from rclpy.qos import QoSProfile, ReliabilityPolicy

from cell_launcher.processes import NodeProcesses

QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


@contextlib.contextmanager
def running_perception(ros_context, domain_id, tmp_path, sim_parameters=None,
                       perception_parameters=None):
    with NodeProcesses(domain_id, log_dir=str(tmp_path)) as processes:
        nodes = {}
        if sim_parameters is not None:
            nodes["sim"] = processes.start_node("sim_bridge_node", parameters={
                "real_time_factor": 0.0, **sim_parameters})
        nodes["perception"] = processes.start_node(
            "perception_node", parameters=perception_parameters or {})
        probe = GraphProbe(ros_context, "perception_test_probe")
        perception = PerceptionProbe(probe)
        try:
            try:
                if sim_parameters is not None:
                    probe.wait_for_graph(timeout_s=60.0)
                perception.wait_ready()
            except TimeoutError as error:
                logs = "\n".join(f"--- {n}:\n{p.output()[-3000:]}" for n, p in nodes.items())
                raise AssertionError(f"{error}\n{logs}") from error
            yield probe, perception, nodes
        finally:
            probe.close()
    for name, process in nodes.items():
        assert not process.alive(), f"{name} still running"


@pytest.fixture
def perception_factory(ros_context, domain_id, tmp_path, robot_description_ok):
    def start(**kwargs):
        return running_perception(ros_context, domain_id, tmp_path, **kwargs)
    return start
