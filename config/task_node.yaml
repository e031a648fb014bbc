# task_node parameters (declared in task_node/node.py with type and range).
task_node:
  ros__parameters:
    cell_description: ""         # path of the cell YAML; "" = config/cells/bin_transfer.yaml
    mode: "async"                # async: sense and plan while the arm moves; sequential: baseline
    time_limit_s: 900.0          # scene time limit [s of sim time]
    autostart: true              # start a run at once; false: wait for the task/start service
    approach_from_target: true   # next pick's approach straight from over the target slot
    corner_blend_m: 0.02         # approach and lift round the corner above the pick [m]; 0: stop
