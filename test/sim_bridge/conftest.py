"""Start the real sim_bridge_node as its own process and a probe node beside it."""

from __future__ import annotations

import contextlib

import pytest
from graph_probe import GraphProbe

from cell_launcher.processes import NodeProcesses


@contextlib.contextmanager
def running_sim_bridge(ros_context, domain_id: int, tmp_path, parameters: dict,
                       probe_name: str = "test_probe"):
    params = {"real_time_factor": 0.0, **parameters}
    with NodeProcesses(domain_id, log_dir=str(tmp_path)) as processes:
        node = processes.start_node("sim_bridge_node", parameters=params)
        probe = GraphProbe(ros_context, probe_name)
        try:
            try:
                probe.wait_for_graph(timeout_s=60.0)
                probe.wait_for_trajectory_path()
            except TimeoutError as error:
                raise AssertionError(f"{error}; node log:\n{node.output()[-3000:]}") from error
            yield probe, node
        finally:
            probe.close()
    assert not node.alive()


@pytest.fixture
def sim_bridge_factory(ros_context, domain_id, tmp_path, robot_description_ok):
    def start(**parameters):
        return running_sim_bridge(ros_context, domain_id, tmp_path, parameters)
    return start
