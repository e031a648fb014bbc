# perception_node parameters (all declared in perception_node/config.py with type and range).
perception_node:
  ros__parameters:
    cell_description: ""         # path of the cell YAML; "" = config/cells/bin_transfer.yaml
    request_timeout_s: 3.0       # how long a request waits for a frame stamped after it [s]
    trigger_capture: true        # ask <camera>/capture for a frame with each request, where
                                 # the driver offers it (a streaming camera is waited for)
    capture_retry_s: 0.4         # ask again after this long without a fresh frame [s]
    publish_annotated: true      # publish perception/annotated (masks, pick points, scores)
