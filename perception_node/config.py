"""perception_node parameters: declared once here, read into a frozen config."""

from __future__ import annotations

from dataclasses import dataclass

from cell_core.parameters import ParameterSpec

PARAMETERS = (
    ParameterSpec("cell_description", "", "path of the cell description YAML; '' = the default "
                  "config/cells/bin_transfer.yaml"),
    ParameterSpec("request_timeout_s", 3.0, "how long a request waits for a frame stamped "
                  "after it, wall time [s]", 0.1, 60.0),
    ParameterSpec("publish_annotated", True, "publish perception/annotated (masks, picks)"),
)


@dataclass(frozen=True)
class PerceptionConfig:
    cell_description: str
    request_timeout_s: float
    publish_annotated: bool
