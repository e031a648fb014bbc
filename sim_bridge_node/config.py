"""sim_bridge_node parameters: declared once here, read into a frozen config."""

from __future__ import annotations

from dataclasses import dataclass

from cell_core.parameters import ParameterSpec

PARAMETERS = (
    ParameterSpec("cell_description", "", "path of the cell description YAML; '' = the default "
                  "config/cells/bin_transfer.yaml"),
    ParameterSpec("seed", 0, "scene seed [1]; /sim/reset moves to seed + 1", 0, 2**31 - 1),
    ParameterSpec("object_count", -1, "objects dropped into the source bin [1]; -1 = the "
                  "description's default mix", -1, 60),
    ParameterSpec("randomize_bins", True, "draw bin poses and sizes within their ranges"),
    ParameterSpec("real_time_factor", 1.0, "sim seconds per wall second [1]; 0 = as fast as "
                  "possible", 0.0, 100.0),
    ParameterSpec("physics_rate_hz", 240.0, "physics step rate, sim time [Hz]", 100.0, 2000.0),
    ParameterSpec("clock_rate_hz", 240.0, "/clock rate, sim time [Hz]; at most the physics "
                  "rate (every node with use_sim_time reads it)", 10.0, 2000.0),
    ParameterSpec("joint_state_rate_hz", 120.0, "/joint_states rate, sim time [Hz]", 100.0,
                  1000.0),
    ParameterSpec("cameras_enabled", True, "render and publish the RGB-D cameras"),
    ParameterSpec("camera_rate_hz", 1.0, "streamed camera rate, sim time [Hz]; 0 = each "
                  "camera's rate_hz from the description. Frames asked for on <camera>/capture "
                  "come on top", 0.0, 90.0),
    ParameterSpec("depth_noise", True, "apply the described D435-class depth noise"),
    ParameterSpec("slip_probability", 0.0, "chance a sealed hold slips off during transfer [1]",
                  0.0, 1.0),
    ParameterSpec("fault_camera_drop_rate", 0.0, "fault injection: share of camera frames "
                  "dropped [1]", 0.0, 0.9),
    ParameterSpec("fault_camera_delay_s", 0.0, "fault injection: camera frames published this "
                  "late, keeping their stamps [s]", 0.0, 2.0),
    ParameterSpec("fault_depth_hole_rate", 0.0, "fault injection: share of depth images given "
                  "a hole with no return [1]", 0.0, 1.0),
    ParameterSpec("fault_stall_s", 0.0, "fault injection: the sim loop blocks this long, once, "
                  "publishing nothing, as in a write blocked in the middleware (at its first "
                  "turn; set while running, ros2 param set, at its next) [s, wall clock]",
                  0.0, 3600.0),
    ParameterSpec("start_tolerance_rad", 0.01, "largest distance of a trajectory's first point "
                  "(at time 0) from the current position [rad]", 0.0, 0.2),
    ParameterSpec("ground_truth_rate_hz", 10.0, "/sim/objects and /sim/scene_summary rate, sim "
                  "time [Hz]", 0.1, 100.0),
    ParameterSpec("diagnostics_rate_hz", 1.0, "/diagnostics rate, sim time [Hz]", 0.1, 10.0),
    ParameterSpec("state_file", "", "where the world is saved, to resume from after a restart "
                  "(sim_bridge_node/world_state.py); '' = not kept"),
    ParameterSpec("state_period_s", 0.2, "how often the world is saved, sim time [s]", 0.01,
                  10.0),
    ParameterSpec("stall_exit_s", 20.0, "the sim loop not turning this long (wall clock: a "
                  "write blocked for good in the middleware) ends the process with its "
                  "threads' tracebacks, for the launcher to start it again "
                  "(cell_core/stall_watchdog.py); above the 10 s a step may wait for a frame at "
                  "rtf 0 [s]; 0 = never", 0.0, 3600.0),
)


@dataclass(frozen=True)
class SimBridgeConfig:
    cell_description: str
    seed: int
    object_count: int
    randomize_bins: bool
    real_time_factor: float
    physics_rate_hz: float
    clock_rate_hz: float
    joint_state_rate_hz: float
    cameras_enabled: bool
    camera_rate_hz: float
    depth_noise: bool
    slip_probability: float
    fault_camera_drop_rate: float
    fault_camera_delay_s: float
    fault_depth_hole_rate: float
    fault_stall_s: float
    start_tolerance_rad: float
    ground_truth_rate_hz: float
    diagnostics_rate_hz: float
    state_file: str
    state_period_s: float
    stall_exit_s: float

    @classmethod
    def defaults(cls, **overrides) -> SimBridgeConfig:
        values = {spec.name: spec.default for spec in PARAMETERS}
        values.update(overrides)
        return cls(**values)
