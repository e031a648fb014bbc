# sim_bridge_node parameters (all declared in sim_bridge_node/config.py with type and range).
sim_bridge_node:
  ros__parameters:
    cell_description: ""         # path of the cell YAML; "" = config/cells/bin_transfer.yaml
    seed: 0                      # scene seed [1]; /sim/reset moves to seed + 1, or to the
                                 # seed set at runtime (ros2 param set /sim_bridge_node seed N)
    object_count: -1             # objects dropped [1]; -1 = the description's default mix
    randomize_bins: true         # draw bin poses/sizes within the description's ranges
    real_time_factor: 1.0        # sim s per wall s [1]; 0 = as fast as possible
    physics_rate_hz: 240.0       # physics step rate, sim time [Hz]
    clock_rate_hz: 240.0         # /clock rate, sim time [Hz] (at most physics_rate_hz)
    joint_state_rate_hz: 120.0   # /joint_states rate, sim time [Hz] (>= 100)
    cameras_enabled: true        # render and publish both RGB-D cameras
    camera_rate_hz: 1.0          # streamed camera rate, sim time [Hz]; 0 = each camera's
                                 # rate_hz. Perception asks for the frames it needs on
                                 # <camera>/capture, so the renderer streams slowly (CPU)
    depth_noise: true            # D435-class depth noise from the description
    slip_probability: 0.0        # chance a sealed hold slips during transfer [1]
    fault_camera_drop_rate: 0.0  # fault injection: share of camera frames dropped [1]
    fault_camera_delay_s: 0.0    # fault injection: frames published late, own stamps [s]
    fault_depth_hole_rate: 0.0   # fault injection: share of depth images with a hole [1]
    fault_stall_s: 0.0           # fault injection: the sim loop blocks this long, once [s]
    start_tolerance_rad: 0.01    # max first-point distance from the current position [rad]
    ground_truth_rate_hz: 10.0   # /sim/objects and /sim/scene_summary rate, sim time [Hz]
    diagnostics_rate_hz: 1.0     # /diagnostics rate, sim time [Hz]
    state_file: ""               # world saved here to resume after a restart; "" = not kept
                                 # (./cell demo sets <out>/sim_state.json)
    state_period_s: 0.2          # how often the world is saved, sim time [s]
    stall_exit_s: 20.0           # sim loop stalled this long (wall): tracebacks, exit 1 [s]
