"""planner_node parameters: declared once here, read into a frozen config."""

from __future__ import annotations

import os
from dataclasses import dataclass

from cell_core.parameters import ParameterSpec

PARAMETERS = (
    ParameterSpec("cell_description", "", "path of the cell description YAML; '' = the default "
                  "config/cells/bin_transfer.yaml"),
    ParameterSpec("cache_dir", "", "where precomputed motion libraries are stored; '' = "
                  "$XDG_CACHE_HOME/pick_place_cell/planner (~/.cache/...)"),
    ParameterSpec("library_grid_points", 5, "approach configurations per bin [1]: 1 (centre) "
                  "or 5 (centre and four quadrants)", choices=(1, 5)),
    ParameterSpec("rrt_star_budget_s", 1.5, "RRT* time per precomputed motion [s]", 0.05, 60.0),
    ParameterSpec("online_budget_s", 1.0, "default RRTConnect time for an online joint "
                  "goal [s]; a request may set budget_s", 0.05, 60.0),
    ParameterSpec("collision_padding_m", 0.01, "clearance planned motions keep from obstacles "
                  "[m]", 0.0, 0.1),
    ParameterSpec("start_tolerance_rad", 0.05, "largest distance of a start=current request's "
                  "start from the latest /joint_states [rad]", 0.001, 1.0),
    ParameterSpec("sample_period_s", 0.02, "time between trajectory points [s]", 0.004, 0.1),
    ParameterSpec("bins_from_perception", False, "plan with the bin poses perception publishes "
                  "on perception/bins (waits for both before building the motion library)"),
    ParameterSpec("bins_wait_s", 60.0, "how long to wait for them before using the nominal "
                  "poses [s]", 1.0, 3600.0),
    ParameterSpec("pairing_timeout_s", 1.0, "how long half a Cartesian request waits for its "
                  "other half [s]", 0.05, 10.0),
    ParameterSpec("fault_failure_rate", 0.0, "fault injection: share of requests answered with "
                  "a failure, whatever they ask [1]", 0.0, 1.0),
)


def default_cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "pick_place_cell", "planner")


@dataclass(frozen=True)
class PlannerConfig:
    cell_description: str
    cache_dir: str
    library_grid_points: int
    rrt_star_budget_s: float
    online_budget_s: float
    collision_padding_m: float
    start_tolerance_rad: float
    sample_period_s: float
    bins_from_perception: bool
    bins_wait_s: float
    pairing_timeout_s: float
    fault_failure_rate: float
