# depth_node for a DAVIS346 (346 x 260): MVSEC bags (dvs_msgs/msg/EventArray on /davis/left/events)
# or a live camera through libcaer_driver (event_camera_msgs/msg/EventPacket, libcaer_cmp);
# events_type auto picks whichever is published.  For libcaer_driver's default topic use
#   ros2 run e2depth_ros depth_node --ros-args --params-file params/davis346.yaml -r /davis/left/events:=/event_camera/events
depth_node:
  ros__parameters:
    checkpoint: ""                  # empty = the shipped model in models/
    device: cpu                     # cpu, cuda, cuda:N
    precision: auto                 # bf16-compile on CPUs with native bf16, else fp32; see docs/node.md
    num_threads: 0                  # by precision: fp32 takes every core, compiled bf16/int8 one (docs/node.md)
    events_topic: /davis/left/events
    events_type: auto
    reliability: best_effort        # both drivers publish best-effort; a reliable subscriber would get nothing
    qos_depth: 100
    frame_id: ""                    # empty = frame_id of the event messages (MVSEC: none; libcaer_driver: camera)
    window_ms: 50.0                 # the paper's 20 Hz windows
    num_bins: 5
    width: 346
    height: 260
    max_depth: 80.0                 # MVSEC / DENSE clip distance
    alpha: 3.70378
    max_backlog_windows: 2           # latency bound ~ (2 + 1) x inference time when behind
    backlog_policy: drop_oldest
    reset_on_time_jump_s: 5.0
    standstill_hold: true            # camera stopped (events fall to noise): repeat the last depth, keep the state
    standstill_hold_ratio: 0.35      # quiet: structured events below this share of the recent level ...
    standstill_hold_max_fraction: 0.7  # ... and under this share of the window's events (docs/node.md)
    standstill_hold_deep_ratio: 0.1  # ... or below this share of the level, whatever the share (no-noise sensors)
    standstill_hold_max_s: 30.0
    ground_camera_height_m: 0.0      # camera height above a flat ground (m): fixes the depth's scale; 0 = off
    ground_camera_pitch_deg: 0.0     # optical axis above the horizon (deg; tilted down < 0)
    ground_monotone_columns: true    # with a height: near depth never falls going up a column (off under overhangs)
    ground_frame: ""                 # e.g. base_footprint: height and pitch from /tf_static (leave the two above at 0)
    publish_color: true
    stats_period_s: 5.0
    # canonical camera (docs/camera.md): the network runs in the shipped model's training camera
    # (f = 64 px: a 346 x 260 DAVIS at f = 223 px runs at 99 x 75, padded 104 x 80, 1.9 GFLOP a step,
    # which one AVX2 core does inside a 50 ms window) once the
    # focal length is known: from the camera_info next to the events (MVSEC, libcaer_driver with a
    # calibration), or set focal_px for a camera that publishes none
    canonical_camera: auto
    camera_info_topic: /davis/left/camera_info
    focal_px: 0.0
    splat: area
