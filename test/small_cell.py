"""The whole cell on a small scene, as fast as possible (or at ``real_time_factor``), for
end-to-end tests: sim_bridge_node with the bins where the scene put them (randomized), the
planner planning where perception sees them (a 1-configuration library with short RRT* runs),
perception and the task node."""

from __future__ import annotations


def start_small_cell(processes, tmp_path, seed: int, objects: int,
                     task_parameters: dict, real_time_factor: float = 0.0) -> dict:
    return {
        "sim": processes.start_node("sim_bridge_node", parameters={
            "seed": seed, "object_count": objects, "real_time_factor": real_time_factor}),
        "planner": processes.start_node("planner_node", parameters={
            "library_grid_points": 1, "rrt_star_budget_s": 0.5,
            "cache_dir": str(tmp_path / "cache"), "bins_from_perception": True}),
        "perception": processes.start_node("perception_node"),
        "task": processes.start_node("task_node", parameters=task_parameters),
    }
