# depth_node for a Prophesee camera through metavision_driver (event_camera_msgs/msg/EventPacket,
# encoding evt3, topic /event_camera/events).  evt3 carries sensor time only (no epoch): the depth
# stamps are sensor time, and a driver restart shows up as a time jump that resets the state.
depth_node:
  ros__parameters:
    checkpoint: ""
    device: cpu
    # bf16-compile on CPUs with native bf16, else fp32 (docs/node.md); with width 0 the first window
    # of each sensor size compiles (seconds; cached on disk afterwards)
    precision: auto
    num_threads: 0                  # by precision: fp32 takes every core, compiled bf16/int8 one (docs/node.md)
    events_topic: /event_camera/events
    events_type: event_camera_msgs/msg/EventPacket
    reliability: best_effort
    qos_depth: 1000                 # metavision_driver sends ~1 packet/ms by default
    frame_id: ""
    window_ms: 50.0
    num_bins: 5
    width: 0                        # 0 = from the messages (e.g. 1280 x 720 for an IMX636)
    height: 0
    max_depth: 80.0
    alpha: 3.70378
    max_backlog_windows: 1          # large sensors: keep latency low rather than queue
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
    # canonical camera (docs/camera.md): give the focal length in px of your lens (e.g. about 1000 px for
    # an IMX636 with an 8 mm lens) or a camera_info source; without one, depth scale is not corrected
    canonical_camera: auto
    camera_info_topic: ""
    focal_px: 0.0
    splat: area
