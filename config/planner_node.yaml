# planner_node parameters (all declared in planner_node/config.py with type and range).
planner_node:
  ros__parameters:
    cell_description: ""         # path of the cell YAML; "" = config/cells/bin_transfer.yaml
    cache_dir: ""                # motion library cache; "" = ~/.cache/pick_place_cell/planner
    library_grid_points: 5       # approach configurations per bin: 1 or 5
    rrt_star_budget_s: 1.5       # RRT* time per precomputed motion [s]
    online_budget_s: 1.0         # default RRTConnect budget for an online joint goal [s]
    collision_padding_m: 0.01    # clearance planned motions keep [m]
    start_tolerance_rad: 0.05    # start=current requests: max distance from /joint_states [rad]
    sample_period_s: 0.02        # time between trajectory points [s]
    bins_from_perception: false  # plan with perception/bins (the demo sets true)
    bins_wait_s: 60.0            # wait this long for them, then use the nominal poses [s]
    pairing_timeout_s: 1.0       # how long half a Cartesian request waits for the other [s]
    fault_failure_rate: 0.0      # fault injection: share of requests answered with a failure
