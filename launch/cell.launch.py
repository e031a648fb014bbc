"""ros2 launch pick_place_cell cell.launch.py: the cell's four nodes, as ./cell demo starts them.

The nodes, their parameter files and parameter overrides come from config/cell_nodes.yaml (read
by cell_core.node_graph, like the launcher does), so this file and ./cell demo cannot drift
apart. Launch arguments: seed, object_count and real_time_factor (sim_bridge_node) and mode
(task_node). To run a real robot driver instead of the simulator, drop sim_bridge_node from
the node list and start the driver with the topics of docs/interfaces.md.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue

from cell_core.node_graph import read_node_graph

ARGUMENTS = {  # launch argument: (node, parameter, default, type)
    "seed": ("sim_bridge_node", "seed", "0", int),
    "object_count": ("sim_bridge_node", "object_count", "-1", int),
    "real_time_factor": ("sim_bridge_node", "real_time_factor", "1.0", float),
    "mode": ("task_node", "mode", "async", str),
}


def generate_launch_description():
    actions = [DeclareLaunchArgument(name, default_value=default)
               for name, (_, _, default, _) in ARGUMENTS.items()]
    for launch in read_node_graph():
        overrides = {parameter: ParameterValue(LaunchConfiguration(name), value_type=kind)
                     for name, (node, parameter, _, kind) in ARGUMENTS.items()
                     if node == launch.node}
        actions.append(Node(package="pick_place_cell", executable=launch.node, name=launch.node,
                            output="screen", respawn=launch.respawn,
                            respawn_delay=launch.respawn_delay_s,
                            respawn_max_retries=launch.respawn_max_retries,
                            parameters=[*launch.params_files, {**launch.parameters,
                                                               **overrides}]))
    return LaunchDescription(actions)
