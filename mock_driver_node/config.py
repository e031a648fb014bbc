"""mock_driver_node parameters: declared once here, read into a frozen config."""

from __future__ import annotations

from dataclasses import dataclass

from cell_core.parameters import ParameterSpec

PARAMETERS = (
    ParameterSpec("cell_description", "", "path of the cell description YAML; '' = the default "
                  "config/cells/bin_transfer.yaml"),
    ParameterSpec("joint_state_rate_hz", 120.0, "/joint_states rate [Hz]", 100.0, 1000.0),
    ParameterSpec("start_tolerance_rad", 0.01, "largest distance of a trajectory's first point "
                  "(at time 0) from the current position [rad]", 0.0, 0.2),
    ParameterSpec("vacuum_follows_suction", True, "the vacuum signal mirrors the suction command "
                  "(as ros2_control's mock components mirror commands); false: never a seal"),
    ParameterSpec("frames_mcap", "", "MCAP recording (./cell demo --record) whose camera frames "
                  "are replayed, restamped; '' = no cameras"),
    ParameterSpec("camera_rate_hz", 0.0, "replay rate [Hz]; 0 = each camera's rate_hz from the "
                  "description", 0.0, 90.0),
    ParameterSpec("diagnostics_rate_hz", 1.0, "/diagnostics rate [Hz]", 0.1, 10.0),
)


@dataclass(frozen=True)
class MockDriverConfig:
    cell_description: str
    joint_state_rate_hz: float
    start_tolerance_rad: float
    vacuum_follows_suction: bool
    frames_mcap: str
    camera_rate_hz: float
    diagnostics_rate_hz: float
