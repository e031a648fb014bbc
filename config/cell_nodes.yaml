# The cell's node graph: the nodes that run, in start order, each with its parameter files
# (relative to the package's share directory: the source tree, or install/share/pick_place_cell)
# and the parameters that override them. Read by ./cell demo and ./cell bench cell
# (cell_launcher) and by launch/cell.launch.py, through cell_core/node_graph.py, so the launcher
# and the launch file start the same graph.
#
# respawn: a node that exits (a crash, a kill) is started again after respawn_delay_s, at most
# respawn_max_retries times, and the others carry on: the task node derives its state from the
# world (it senses again), so a restarted node continues the run. The launcher and launch_ros
# both honour these keys.
nodes:
  - node: sim_bridge_node        # or a real robot driver offering the same interface
    params_files: [config/sim_bridge_node.yaml]
    respawn: true
    respawn_delay_s: 2.0
  - node: planner_node
    params_files: [config/planner_node.yaml]
    respawn: true
    respawn_delay_s: 2.0
    parameters:
      bins_from_perception: true # plan against the bins perception measures
  - node: perception_node
    params_files: [config/perception_node.yaml]
    respawn: true
    respawn_delay_s: 2.0
  - node: task_node
    params_files: [config/task_node.yaml]
    respawn: true
    respawn_delay_s: 2.0
