"""The cell's node graph (config/cell_nodes.yaml): which nodes run, with which parameters.

One reader for the two ways the cell is started: ``./cell demo`` (cell_launcher) and
``ros2 launch pick_place_cell cell.launch.py``. Parameter file paths in the YAML are relative to
the package's share directory and come back absolute; a missing file, an unknown node or a
misspelt key is refused with the file and key named.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field

import yaml

from cell_core.description import package_share_dir
from cell_core.errors import CellDescriptionError

NODE_EXECUTABLES = ("sim_bridge_node", "perception_node", "planner_node", "task_node",
                    "mock_driver_node")
_NODE_KEYS = {"node", "params_files", "parameters", "respawn", "respawn_delay_s",
              "respawn_max_retries"}
_SCALARS = (bool, int, float, str)


@dataclass(frozen=True)
class NodeLaunch:
    """One node of the graph: the executable, its parameter files and parameter overrides."""

    node: str
    params_files: tuple[str, ...]
    parameters: dict = field(default_factory=dict)
    # A node that exits is started again after respawn_delay_s, at most respawn_max_retries
    # times (launch_ros's Node respawn, respawn_delay and respawn_max_retries).
    respawn: bool = False
    respawn_delay_s: float = 2.0
    respawn_max_retries: int = 3

    def with_parameters(self, overrides: dict) -> NodeLaunch:
        return dataclasses.replace(self, parameters={**self.parameters, **overrides})


def default_node_graph_path() -> str:
    return os.path.join(package_share_dir(), "config", "cell_nodes.yaml")


def read_node_graph(path: str | None = None) -> tuple[NodeLaunch, ...]:
    path = os.path.abspath(path or default_node_graph_path())
    if not os.path.isfile(path):
        raise CellDescriptionError(path, "<file>", "<missing>", "an existing YAML file")
    with open(path, encoding="utf-8") as stream:
        try:
            data = yaml.safe_load(stream)
        except yaml.YAMLError as error:
            raise CellDescriptionError(path, "<yaml>", str(error).splitlines()[0],
                                       "valid YAML") from error
    if not isinstance(data, dict) or set(data) != {"nodes"} or not isinstance(data["nodes"], list):
        raise CellDescriptionError(path, "<top level>", data, "a mapping with one key, 'nodes'"
                                   ", holding a list")
    share = package_share_dir()
    launches, seen = [], set()
    for index, entry in enumerate(data["nodes"]):
        where = f"nodes[{index}]"
        if not isinstance(entry, dict) or not set(entry) <= _NODE_KEYS or "node" not in entry:
            raise CellDescriptionError(path, where, entry, "a mapping with 'node' and optional"
                                       f" keys {sorted(_NODE_KEYS - {'node'})}")
        node = entry["node"]
        if node not in NODE_EXECUTABLES or node in seen:
            raise CellDescriptionError(path, f"{where}.node", node,
                                       f"one of {list(NODE_EXECUTABLES)}, each at most once")
        seen.add(node)
        files = entry.get("params_files", [])
        if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
            raise CellDescriptionError(path, f"{where}.params_files", files, "a list of paths")
        absolute = []
        for position, name in enumerate(files):
            full = name if os.path.isabs(name) else os.path.join(share, name)
            if not os.path.isfile(full):
                raise CellDescriptionError(path, f"{where}.params_files[{position}]", name,
                                           f"an existing file (looked for {full})")
            absolute.append(full)
        parameters = entry.get("parameters", {}) or {}
        if not isinstance(parameters, dict) or not all(
                isinstance(k, str) and isinstance(v, _SCALARS) for k, v in parameters.items()):
            raise CellDescriptionError(path, f"{where}.parameters", parameters,
                                       "a mapping of parameter names to scalars")
        respawn = entry.get("respawn", False)
        if not isinstance(respawn, bool):
            raise CellDescriptionError(path, f"{where}.respawn", respawn, "true or false")
        delay_s = entry.get("respawn_delay_s", 2.0)
        if isinstance(delay_s, bool) or not isinstance(delay_s, int | float) or delay_s < 0:
            raise CellDescriptionError(path, f"{where}.respawn_delay_s", delay_s,
                                       "a number of seconds >= 0")
        retries = entry.get("respawn_max_retries", 3)
        if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
            raise CellDescriptionError(path, f"{where}.respawn_max_retries", retries,
                                       "an integer >= 0")
        launches.append(NodeLaunch(node, tuple(absolute), dict(parameters), respawn,
                                   float(delay_s), retries))
    if not launches:
        raise CellDescriptionError(path, "nodes", [], "at least one node")
    return tuple(launches)
