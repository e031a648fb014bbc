"""Declare a node's parameters once (type, default, unit, range) and read them validated.

The model is generate_parameter_library's parameters.yaml: each parameter has one
``ParameterSpec``; ``read_parameters`` declares them all on the node, checks them together and
returns a plain dict for the node's frozen config. An invalid value raises ``ParameterError``
naming the parameter, the value and the allowed range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rcl_interfaces.msg import ParameterDescriptor

from cell_core.errors import ParameterError


@dataclass(frozen=True)
class ParameterSpec:
    name: str
    default: object  # its Python type is the parameter's type
    description: str  # includes the unit
    low: float | None = None
    high: float | None = None
    choices: tuple | None = None

    def allowed(self) -> str:
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        kind = type(self.default).__name__
        if self.low is not None or self.high is not None:
            return f"a {kind} in [{self.low}, {self.high}]"
        return f"a {kind}"

    def check(self, node_name: str, value: object) -> object:
        kind = type(self.default)
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if type(value) is not kind:
            raise ParameterError(node_name, self.name, value, self.allowed())
        if kind in (int, float):
            if not math.isfinite(value) or (
                (self.low is not None and value < self.low)
                or (self.high is not None and value > self.high)
            ):
                raise ParameterError(node_name, self.name, value, self.allowed())
        if self.choices is not None and value not in self.choices:
            raise ParameterError(node_name, self.name, value, self.allowed())
        return value


def read_parameters(node, specs: tuple[ParameterSpec, ...], argv=None) -> dict:
    """Declare ``specs`` on ``node`` (dynamic typing, so a wrong type gets our message), after
    checking the node's parameter files and overrides on the command line against them (a
    misspelt key would otherwise be ignored)."""
    import sys

    from cell_core.parameter_sources import check_against_specs

    check_against_specs(node.get_name(), node.get_fully_qualified_name(), specs,
                        sys.argv if argv is None else argv)
    values = {}
    for spec in specs:
        descriptor = ParameterDescriptor(description=spec.description, dynamic_typing=True)
        value = node.declare_parameter(spec.name, spec.default, descriptor).value
        values[spec.name] = spec.check(node.get_name(), value)
    return values


def describe(specs: tuple[ParameterSpec, ...]) -> str:
    """Markdown table of the parameters, for docs."""
    rows = ["| parameter | default | allowed | meaning |", "|---|---|---|---|"]
    rows += [f"| `{s.name}` | `{s.default!r}` | {s.allowed()} | {s.description} |" for s in specs]
    return "\n".join(rows)


def accept_updates(node, specs: tuple[ParameterSpec, ...], dynamic: tuple[str, ...], on_update):
    """Let ``ros2 param set`` change the parameters named in ``dynamic`` while the node runs
    (each checked against its spec, ``on_update(name, value)`` called once it is accepted);
    every other parameter is refused with a reason: it is read at start only."""
    from rcl_interfaces.msg import SetParametersResult

    by_name = {spec.name: spec for spec in specs}

    def callback(parameters):
        checked = []
        for parameter in parameters:
            if parameter.name not in dynamic:
                return SetParametersResult(successful=False, reason=(
                    f"{parameter.name} is read at start only (runtime: {', '.join(dynamic)})"))
            try:
                checked.append((parameter.name,
                                by_name[parameter.name].check(node.get_name(), parameter.value)))
            except ParameterError as error:
                return SetParametersResult(successful=False, reason=str(error))
        for name, value in checked:
            on_update(name, value)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(callback)
