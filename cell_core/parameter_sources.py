"""What a node's command line gives it: ``--params-file`` files and ``-p name:=value`` overrides.

rcl reads both, but ignores a key no node declares (a typo in a parameter file is silently
lost) and fails on a missing or broken file with a traceback. These checks run first: a missing
or unreadable file, a key that is not one of the node's parameters (with the closest name
suggested) and a value outside a parameter's type or range are refused with the file and key
named (``CellDescriptionError``; ``ParameterError`` for a ``-p`` override).
"""

from __future__ import annotations

import difflib
import os
from dataclasses import dataclass, field

import yaml

from cell_core.errors import CellDescriptionError, ParameterError

_TAKES_VALUE = {"-r", "--remap", "-e", "--enclave", "--log-level", "--log-config-file",
                "--log-file-name"}


@dataclass
class RosArguments:
    params_files: list[str] = field(default_factory=list)
    overrides: dict[str, str] = field(default_factory=dict)  # name -> value text


def ros_arguments(argv) -> RosArguments:
    """The ``--ros-args`` sections of ``argv`` (each ends at ``--`` or the end)."""
    found, inside, index = RosArguments(), False, 0
    argv = list(argv or [])
    while index < len(argv):
        word = argv[index]
        if word == "--ros-args":
            inside = True
        elif word == "--":
            inside = False
        elif inside and word == "--params-file" and index + 1 < len(argv):
            found.params_files.append(argv[index + 1])
            index += 1
        elif inside and word in ("-p", "--param") and index + 1 < len(argv):
            name, _, value = argv[index + 1].partition(":=")
            found.overrides[name] = value
            index += 1
        elif inside and word in _TAKES_VALUE:
            index += 1
        index += 1
    return found


def _load(path: str):
    if not os.path.isfile(path):
        raise CellDescriptionError(path, "<file>", "<missing>", "an existing parameter file")
    try:
        with open(path, encoding="utf-8") as stream:
            return yaml.safe_load(stream)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"<yaml line {mark.line + 1}>" if mark else "<yaml>"
        raise CellDescriptionError(path, where, str(error).splitlines()[0],
                                   "valid YAML") from error


def check_files_readable(argv) -> None:
    """Every ``--params-file`` exists and is YAML of the ROS parameter-file shape."""
    for path in ros_arguments(argv).params_files:
        data = _load(path)
        if not isinstance(data, dict):
            raise CellDescriptionError(path, "<top level>", data,
                                       "a mapping of node names to {ros__parameters: {...}}")
        for node_key, section in data.items():
            if not isinstance(section, dict) or set(section) != {"ros__parameters"} or \
                    not isinstance(section["ros__parameters"], dict):
                raise CellDescriptionError(path, str(node_key), section,
                                           "a mapping with the one key ros__parameters")


def _flatten(values: dict, prefix: str = "") -> dict:
    flat = {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def _applies(node_key: str, node_name: str, full_name: str) -> str | None:
    """'own' for the node's own section, 'shared' for a wildcard one, None otherwise."""
    key = str(node_key)
    if key in (node_name, full_name, full_name.lstrip("/")):
        return "own"
    if key in ("/**", "**"):
        return "shared"
    return None


def _allowed_names(names, unknown: str) -> str:
    close = difflib.get_close_matches(unknown, names, n=1)
    hint = f"did you mean '{close[0]}'? " if close else ""
    return f"{hint}the parameters of this node are {', '.join(sorted(names))}"


def check_against_specs(node_name: str, full_name: str, specs, argv) -> None:
    """The node's sections of its parameter files and its ``-p`` overrides, against ``specs``."""
    by_name = {spec.name: spec for spec in specs}
    arguments = ros_arguments(argv)
    for path in arguments.params_files:
        data = _load(path) or {}
        for node_key, section in data.items():
            scope = _applies(node_key, node_name, full_name)
            if scope is None or not isinstance(section, dict):
                continue
            values = _flatten(section.get("ros__parameters") or {})
            for name, value in values.items():
                key_path = f"{node_key}.ros__parameters.{name}"
                spec = by_name.get(name)
                if spec is None and name == "use_sim_time":  # rclpy declares it itself
                    continue
                if spec is None:
                    if scope == "own":
                        raise CellDescriptionError(path, key_path, value,
                                                   _allowed_names(by_name, name))
                    continue
                try:
                    spec.check(node_name, value)
                except ParameterError as error:
                    raise CellDescriptionError(path, key_path, value, error.allowed) from None
    for name, value in arguments.overrides.items():
        if name not in by_name and name != "use_sim_time":
            raise ParameterError(node_name, name, value, _allowed_names(by_name, name))


def where_set(node_name: str, name: str, argv) -> str | None:
    """Where the command line set parameter ``name`` of ``node_name``: a ``-p`` override, or
    the last parameter file whose section for the node has it; None where it is the default."""
    arguments = ros_arguments(argv)
    if name in arguments.overrides:
        return f"-p {name}:={arguments.overrides[name]}"
    found = None
    for path in arguments.params_files:
        try:
            data = _load(path) or {}
        except CellDescriptionError:
            continue
        for node_key, section in data.items():
            if _applies(node_key, node_name, "/" + node_name) and isinstance(section, dict) \
                    and name in _flatten(section.get("ros__parameters") or {}):
                found = f"{path}: key '{node_key}.ros__parameters.{name}'"
    return found
