# Encoder board driver (contiro_drivers/encoder_node). Load after config/rig.yaml:
#   encoder_node --ros-args --params-file config/rig.yaml --params-file config/encoder.yaml \
#     -p port:=/dev/ttyACM1
# `port` is required and not set here (a guessed serial device may be another device): the
# graphs (config/graphs/*.yaml) give it; the mock: <device_dir>/encoders.
# Live (ros2 param set, acts at once): read_rate_hz, reconnect_*_backoff_s, stale_timeout_s;
# all others read-only.
# angle_k = directions[k] * (unwrapped count - offset_counts[k]) * 2 pi / 4096  [rad]
encoder:
  ros__parameters:
    baud_rate: 115200                 # nominal on USB-CDC
    period_ms: 10                     # SET_PERIOD sent on every connect (100 Hz)
    offset_counts: [0, 0, 0, 0]       # raw count meaning 0 rad, enc_0..enc_3 (0..4095)
    directions: [1, 1, 1, 1]          # +1 or -1 per channel
    read_rate_hz: 250.0               # port polling rate when read_on_data is false;
                                      # with the watcher: a backstop timer at min(this, 25 Hz)
    read_on_data: true                # read the moment bytes arrive (watcher thread)
    stamp_source: receipt             # or board_clock: the frame's board counter on the node clock
    reconnect_min_backoff_s: 0.05
    reconnect_max_backoff_s: 0.5
    stale_timeout_s: 0.2
    diagnostics_period_s: 1.0
    autostart: true                   # configure + activate at start (false: a lifecycle manager does)
