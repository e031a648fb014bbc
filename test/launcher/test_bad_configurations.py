"""Malformed configurations are refused at start, each with one line naming the file and the key
(exit status 2, no traceback, no process left): misspelt keys (rcl alone would ignore them),
wrong types, values out of range, missing or broken files, a bad cell description, a misspelt
-p override. The node list (config/cell_nodes.yaml) has its own cases in test_node_graph.py."""

from __future__ import annotations

import os
import subprocess

import pytest
import yaml

from cell_launcher.processes import REPO_ROOT, node_command, node_environment


def _params(node: str) -> dict:
    with open(os.path.join(REPO_ROOT, "config", f"{node}.yaml"), encoding="utf-8") as stream:
        return yaml.safe_load(stream)


def _set(node: str, key: str, value):
    def write(directory):
        data = _params(node)
        data[node]["ros__parameters"][key] = value
        path = directory / f"{node}.yaml"
        path.write_text(yaml.safe_dump(data))
        return str(path)
    return write


def _raw(node: str, text: str):
    def write(directory):
        path = directory / f"{node}.yaml"
        path.write_text(text)
        return str(path)
    return write


def _bad_cell(directory):
    with open(os.path.join(REPO_ROOT, "config", "cells", "bin_transfer.yaml"),
              encoding="utf-8") as stream:
        cell = yaml.safe_load(stream)
    cell["bins"]["source"]["inner_size_m"] = [0.4, -0.3, 0.2]
    cell_path = directory / "cell.yaml"
    cell_path.write_text(yaml.safe_dump(cell))
    return _set("task_node", "cell_description", str(cell_path))(directory), str(cell_path)


CASES = [  # (node, how the params file is made, the key the message must name)
    ("task_node", _set("task_node", "mdoe", "async"), "task_node.ros__parameters.mdoe"),
    ("task_node", _set("task_node", "time_limit_s", "long"),
     "task_node.ros__parameters.time_limit_s"),
    ("task_node", _set("task_node", "time_limit_s", -5.0),
     "task_node.ros__parameters.time_limit_s"),
    ("task_node", _set("task_node", "mode", "fast"), "task_node.ros__parameters.mode"),
    ("task_node", _set("task_node", "autostart", "yes"), "task_node.ros__parameters.autostart"),
    ("task_node", _raw("task_node", "task_node:\n  ros__parameters:\n    mode: [async\n"),
     "<yaml"),
    ("task_node", _raw("task_node", "task_node:\n  parameters:\n    mode: async\n"),
     "'task_node'"),
    ("sim_bridge_node", _set("sim_bridge_node", "real_time_factr", 1.0),
     "sim_bridge_node.ros__parameters.real_time_factr"),
    ("sim_bridge_node", _set("sim_bridge_node", "physics_rate_hz", 5.0),
     "sim_bridge_node.ros__parameters.physics_rate_hz"),
    ("sim_bridge_node", _set("sim_bridge_node", "cameras_enabled", "on"),
     "sim_bridge_node.ros__parameters.cameras_enabled"),
    ("sim_bridge_node", _set("sim_bridge_node", "object_count", 500),
     "sim_bridge_node.ros__parameters.object_count"),
    ("planner_node", _set("planner_node", "rrt_star_budget", 1.0),
     "planner_node.ros__parameters.rrt_star_budget"),
    ("planner_node", _set("planner_node", "library_grid_points", 3),
     "planner_node.ros__parameters.library_grid_points"),
    ("planner_node", _set("planner_node", "collision_padding_m", -0.1),
     "planner_node.ros__parameters.collision_padding_m"),
    ("perception_node", _set("perception_node", "request_timeout", 3.0),
     "perception_node.ros__parameters.request_timeout"),
    ("perception_node", _set("perception_node", "request_timeout_s", 0.0),
     "perception_node.ros__parameters.request_timeout_s"),
    ("mock_driver_node", _set("mock_driver_node", "joint_state_rate_hz", 10.0),
     "mock_driver_node.ros__parameters.joint_state_rate_hz"),
    ("mock_driver_node", _set("mock_driver_node", "frames_mcap", "/nonexistent/run.mcap"),
     "frames_mcap"),
]


def _start(domain_id, command):
    result = subprocess.run(command, env=node_environment(domain_id), capture_output=True,
                            text=True, timeout=90, start_new_session=True)
    assert result.returncode == 2, (result.returncode, result.stderr[-2000:])
    assert "refusing to start" in result.stderr, result.stderr[-2000:]
    assert "Traceback" not in result.stderr, result.stderr[-2000:]
    return result.stderr


@pytest.mark.parametrize("node, make, key", CASES,
                         ids=[f"{n}-{k.rsplit('.', 1)[-1]}" for n, _, k in CASES])
def test_bad_parameter_file_is_refused_naming_file_and_key(domain_id, tmp_path, node, make,
                                                           key):
    path = make(tmp_path)
    stderr = _start(domain_id, node_command(node, params_files=[path]))
    assert path in stderr and key in stderr, stderr[-2000:]


def test_missing_parameter_file_is_refused_naming_it(domain_id, tmp_path):
    path = str(tmp_path / "no_such_params.yaml")
    stderr = _start(domain_id, node_command("task_node", params_files=[path]))
    assert path in stderr and "<file>" in stderr


def test_bad_cell_description_is_refused_naming_its_file_and_key(domain_id, tmp_path):
    params, cell = _bad_cell(tmp_path)
    stderr = _start(domain_id, node_command("task_node", params_files=[params]))
    assert cell in stderr and "bins.source.inner_size_m" in stderr, stderr[-2000:]


def test_misspelt_override_is_refused_naming_it(domain_id):
    stderr = _start(domain_id, node_command("sim_bridge_node", parameters={"sed": 3}))
    assert "'sed'" in stderr and "did you mean 'seed'" in stderr, stderr[-2000:]
