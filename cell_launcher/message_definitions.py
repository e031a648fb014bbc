"""Complete message definitions in rosbag2's ``ros2msg`` encoding, from the installed .msg files.

A recording (MCAP, ROS 2 profile) carries, for each message type, the type's .msg text followed
by the text of every type its fields use, recursively, each after a line of 80 ``=`` and a line
``MSG: pkg/msg/Type`` (rosbag2's docs/message_definition_encoding.md). Tools that know none of
our types ahead of time (Foxglove, ros2 bag info, the mcap readers) decode with it.

The .msg files are looked up in the ``share/<package>/msg/`` folders of ``AMENT_PREFIX_PATH`` and
of this Python's prefix (where the PyPI ROS wheels put them).
"""

from __future__ import annotations

import os
import re
import sys

PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
              "int32", "uint32", "int64", "uint64", "string", "wstring"}
SEPARATOR = "=" * 80


class MessageDefinitionError(LookupError):
    """A message type's .msg file is not installed in any of the searched prefixes."""


def _prefixes() -> list[str]:
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return [*prefixes, sys.prefix]


def _split(type_name: str) -> tuple[str, str]:
    parts = type_name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise MessageDefinitionError(f"'{type_name}' is not a message type like pkg/msg/Type")


def msg_text(type_name: str) -> str:
    package, name = _split(type_name)
    searched = []
    for prefix in _prefixes():
        path = os.path.join(prefix, "share", package, "msg", f"{name}.msg")
        searched.append(path)
        if os.path.isfile(path):
            with open(path, encoding="utf-8") as stream:
                return stream.read()
    raise MessageDefinitionError(f"no .msg file for '{type_name}'; looked in {searched}")


def field_types(text: str, package: str) -> list[str]:
    """The non-primitive types (``pkg/msg/Type``) the fields of a .msg text use, in order."""
    found = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        if len(tokens) < 2 or "=" in tokens[1] or (len(tokens) > 2 and tokens[2].startswith("=")):
            continue  # a constant: always a primitive
        base = re.sub(r"\[[^\]]*\]$", "", tokens[0])
        base = re.sub(r"<=\d+$", "", base)
        if base in PRIMITIVES:
            continue
        field_package, field_name = _split(base) if "/" in base else (package, base)
        found.append(f"{field_package}/msg/{field_name}")
    return found


def complete_definition(type_name: str) -> str:
    """The ros2msg complete definition of ``type_name`` (e.g. ``sensor_msgs/msg/Image``)."""
    package, name = _split(type_name)
    top = f"{package}/msg/{name}"
    texts = {top: msg_text(top)}
    order = []
    pending = field_types(texts[top], package)
    while pending:
        dependency = pending.pop(0)
        if dependency in texts:
            continue
        texts[dependency] = msg_text(dependency)
        order.append(dependency)
        pending.extend(field_types(texts[dependency], _split(dependency)[0]))
    parts = [texts[top].rstrip("\n")]
    for dependency in order:
        parts.append(f"{SEPARATOR}\nMSG: {dependency}\n{texts[dependency].rstrip(chr(10))}")
    return "\n".join(parts) + "\n"
