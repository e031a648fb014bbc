"""perception_node parameters: declared once here, read into a frozen config."""

from __future__ import annotations

from dataclasses import dataclass

from cell_core.parameters import ParameterSpec

PARAMETERS = (
    ParameterSpec("cell_description", "", "path of the cell description YAML; '' = the default "
                  "config/cells/bin_transfer.yaml"),
    ParameterSpec("request_timeout_s", 3.0, "how long a request waits for a frame stamped "
                  "after it, wall time [s]", 0.1, 60.0),
    ParameterSpec("trigger_capture", True, "ask the camera for a frame on <camera>/capture "
                  "(std_srvs/Trigger) with each request, where the driver offers it; a "
                  "streaming camera without it is just waited for"),
    ParameterSpec("capture_retry_s", 0.4, "ask again when no frame stamped after the request "
                  "came this long after the last ask (a dropped frame), wall time [s]", 0.05,
                  10.0),
    ParameterSpec("publish_annotated", True, "publish perception/annotated (masks, picks)"),
)


@dataclass(frozen=True)
class PerceptionConfig:
    cell_description: str
    request_timeout_s: float
    trigger_capture: bool
    capture_retry_s: float
    publish_annotated: bool
