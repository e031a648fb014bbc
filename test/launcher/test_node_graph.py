"""The node graph (config/cell_nodes.yaml) is the one list the launcher and the launch file read.

launch and launch_ros are not installable here, so the launch file is executed against stand-ins
that record the actions it creates; what it would start is compared with what ./cell demo
starts (NodeProcesses.start_graph, with the process start captured).
"""

from __future__ import annotations

import ast
import importlib.util
import os
import sys
import types

import pytest
import yaml

from cell_core.errors import CellDescriptionError
from cell_core.node_graph import NODE_EXECUTABLES, read_node_graph
from cell_launcher import demo
from cell_launcher.processes import NodeProcesses

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
LAUNCH_FILE = os.path.join(ROOT, "launch", "cell.launch.py")


class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stand_in_modules() -> dict:
    modules = {name: types.ModuleType(name) for name in (
        "launch", "launch.actions", "launch.substitutions", "launch_ros", "launch_ros.actions",
        "launch_ros.parameter_descriptions")}
    modules["launch"].LaunchDescription = type("LaunchDescription", (_Recorded,), {})
    modules["launch.actions"].DeclareLaunchArgument = type("DeclareLaunchArgument",
                                                           (_Recorded,), {})
    modules["launch.substitutions"].LaunchConfiguration = type("LaunchConfiguration",
                                                               (_Recorded,), {})
    modules["launch_ros.actions"].Node = type("Node", (_Recorded,), {})
    modules["launch_ros.parameter_descriptions"].ParameterValue = type("ParameterValue",
                                                                       (_Recorded,), {})
    return modules


def _launch_description(monkeypatch):
    for name, module in _stand_in_modules().items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("cell_launch_file", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module, module.generate_launch_description()


def _setup_py_nodes() -> tuple:
    tree = ast.parse(open(os.path.join(ROOT, "setup.py"), encoding="utf-8").read())
    for statement in tree.body:
        if isinstance(statement, ast.Assign) and statement.targets[0].id == "NODES":
            return tuple(ast.literal_eval(statement.value))
    raise AssertionError("setup.py has no NODES")


def test_graph_names_the_cell_nodes_once_with_existing_parameter_files():
    launches = read_node_graph()
    assert [launch.node for launch in launches] == [
        "sim_bridge_node", "planner_node", "perception_node", "task_node"]
    assert set(NODE_EXECUTABLES) == set(_setup_py_nodes()) == {
        *(launch.node for launch in launches), "mock_driver_node"}
    for launch in launches:
        assert launch.params_files, launch.node
        for path in launch.params_files:
            assert os.path.isabs(path) and os.path.isfile(path), path
            with open(path, encoding="utf-8") as stream:
                declared = yaml.safe_load(stream)[launch.node]["ros__parameters"]
            assert set(launch.parameters) <= set(declared), (launch.node, launch.parameters)


def test_launch_file_starts_the_graph_the_launcher_starts(monkeypatch):
    module, description = _launch_description(monkeypatch)
    (actions,) = description.args
    nodes = [a for a in actions if type(a).__name__ == "Node"]
    declared = [a.args[0] for a in actions if type(a).__name__ == "DeclareLaunchArgument"]
    assert declared == list(module.ARGUMENTS)

    captured = []
    monkeypatch.setattr(NodeProcesses, "start", lambda self, name, command: captured.append(
        (name, command)) or name)
    args = demo.build_parser().parse_args([])
    NodeProcesses(domain_id=0).start_graph(read_node_graph(), demo.demo_overrides(args))

    assert [n.kwargs["executable"] for n in nodes] == [name for name, _ in captured]
    for node, launch in zip(nodes, read_node_graph(), strict=True):  # the launcher's supervisor
        assert (node.kwargs["respawn"], node.kwargs["respawn_delay"],
                node.kwargs["respawn_max_retries"]) == (
            launch.respawn, launch.respawn_delay_s, launch.respawn_max_retries)
    for node, (name, command) in zip(nodes, captured, strict=True):
        assert node.kwargs["package"] == "pick_place_cell"
        *files, parameters = node.kwargs["parameters"]
        launcher_files = [command[i + 1] for i, word in enumerate(command)
                          if word == "--params-file"]
        assert files == launcher_files, name
        launcher_parameters = dict(word.split(":=", 1) for i, word in enumerate(command)
                                   if i and command[i - 1] == "-p")
        assert set(parameters) == set(launcher_parameters), name
        for launch_argument, (target, parameter, default, kind) in module.ARGUMENTS.items():
            if target == name:
                value = parameters[parameter]
                assert value.args[0].args[0] == launch_argument
                assert value.kwargs["value_type"] is kind
                # ros2 launch's default is ./cell demo's default.
                assert kind(default) == kind(launcher_parameters[parameter]), launch_argument


@pytest.mark.parametrize("entry, key", [
    ({"node": "sim_brige_node", "params_files": ["config/sim_bridge_node.yaml"]}, "nodes[0].node"),
    ({"node": "task_node", "params_files": ["config/no_such.yaml"]}, "nodes[0].params_files[0]"),
    ({"node": "task_node", "param_files": ["config/task_node.yaml"]}, "nodes[0]"),
    ({"node": "task_node", "parameters": {"mode": [1, 2]}}, "nodes[0].parameters"),
    ({"node": "task_node", "respawn": "yes"}, "nodes[0].respawn"),
    ({"node": "task_node", "respawn_delay_s": -1}, "nodes[0].respawn_delay_s"),
    ({"node": "task_node", "respawn_max_retries": 1.5}, "nodes[0].respawn_max_retries"),
])
def test_bad_graph_is_refused_naming_file_and_key(tmp_path, entry, key):
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump({"nodes": [entry]}))
    with pytest.raises(CellDescriptionError) as raised:
        read_node_graph(str(path))
    assert raised.value.key_path == key
    assert str(path) in str(raised.value)
