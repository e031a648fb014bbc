# mock_driver_node parameters (all declared in mock_driver_node/config.py with type and range).
# Start it instead of sim_bridge_node: ./cell run mock_driver_node --ros-args --params-file ...
mock_driver_node:
  ros__parameters:
    cell_description: ""         # path of the cell YAML; "" = config/cells/bin_transfer.yaml
    joint_state_rate_hz: 120.0   # /joint_states rate [Hz] (>= 100)
    start_tolerance_rad: 0.01    # max first-point distance from the current position [rad]
    vacuum_follows_suction: true # the vacuum signal mirrors the suction command
    frames_mcap: ""              # replay the camera frames of this recording; "" = no cameras
    camera_rate_hz: 0.0          # replay rate [Hz]; 0 = each camera's rate_hz
    diagnostics_rate_hz: 1.0     # /diagnostics rate [Hz]
