"""./cell topics, echo and hz against a running sim_bridge_node; their parts without a graph."""

from __future__ import annotations

import math
import os
import subprocess

import numpy as np
import pytest
import yaml
from sensor_msgs.msg import JointState

from cell_launcher.graph_tools import message_yaml, rate_summary, to_plain
from cell_launcher.processes import NodeProcesses, node_environment

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
JOINT_STATE_RATE_HZ = 120.0  # set below; the hz figure must come out near it


def test_message_to_yaml_truncates_arrays_and_keeps_nan_readable():
    message = JointState(name=[f"j{i}" for i in range(7)], position=[0.1] * 7,
                         velocity=[math.nan] * 7)
    plain = yaml.safe_load(message_yaml(message, truncate=3).rstrip("-\n"))
    assert plain["name"] == ["j0", "j1", "j2", "..."]
    assert plain["velocity"][:3] == ["nan"] * 3
    assert to_plain(message, None)["position"] == pytest.approx([0.1] * 7)
    assert plain["header"]["stamp"] == {"sec": 0, "nanosec": 0}


def test_rate_summary_of_regular_arrivals():
    summary = rate_summary(list(np.arange(0.0, 1.0, 0.01)))
    assert summary["average_rate_hz"] == pytest.approx(100.0)
    assert summary["window"] == 99
    assert rate_summary([0.0]) is None


@pytest.fixture(scope="module")
def graph(tmp_path_factory, domain_id, robot_description_ok):
    log_dir = tmp_path_factory.mktemp("graph_tools")
    with NodeProcesses(domain_id, log_dir=str(log_dir)) as processes:
        node = processes.start_node("sim_bridge_node", parameters={
            "cameras_enabled": False, "object_count": 0, "real_time_factor": 1.0,
            "joint_state_rate_hz": JOINT_STATE_RATE_HZ})
        yield node, node_environment(domain_id)


def _cell(env, *args, timeout_s=60.0):
    return subprocess.run([os.path.join(ROOT, "cell"), *args], env=env, capture_output=True,
                          text=True, timeout=timeout_s)


def test_topics_lists_the_driver_interface_with_types(graph):
    node, env = graph
    result = _cell(env, "topics", "--discovery-s", "4")
    assert result.returncode == 0, result.stderr + node.output()[-2000:]
    lines = set(result.stdout.splitlines())
    for expected in ("/joint_states [sensor_msgs/msg/JointState]",
                     "/gripper/vacuum [std_msgs/msg/Bool]",
                     "/arm_controller/joint_trajectory [trajectory_msgs/msg/JointTrajectory]",
                     "/clock [rosgraph_msgs/msg/Clock]"):
        assert expected in lines, result.stdout


def test_echo_once_prints_one_joint_state_as_yaml(graph, cell):
    _, env = graph
    result = _cell(env, "echo", "joint_states", "--once", "--discovery-s", "20")
    assert result.returncode == 0, result.stderr
    documents = [d for d in yaml.safe_load_all(result.stdout) if d is not None]
    assert len(documents) == 1
    (message,) = documents
    assert message["name"] == list(cell.arm.joint_names)
    assert len(message["position"]) == len(cell.arm.joint_names)
    assert message["header"]["stamp"]["sec"] >= 0


def test_hz_measures_the_joint_state_rate(graph):
    _, env = graph
    result = _cell(env, "hz", "/joint_states", "--duration-s", "4", "--discovery-s", "20")
    assert result.returncode == 0, result.stderr
    rates = [float(line.split(":")[1]) for line in result.stdout.splitlines()
             if line.startswith("average rate:")]
    assert rates, result.stdout
    assert rates[-1] == pytest.approx(JOINT_STATE_RATE_HZ, rel=0.2), result.stdout


def test_echo_of_a_topic_nobody_publishes_names_it(graph):
    _, env = graph
    result = _cell(env, "echo", "/no_such_topic", "--discovery-s", "1")
    assert result.returncode == 2
    assert "'/no_such_topic'" in result.stderr
