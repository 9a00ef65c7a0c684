# HC-SR04 sonar board driver (contiro_drivers/hcsr04_node). Load after config/rig.yaml:
#   hcsr04_node --ros-args --params-file config/rig.yaml --params-file config/hcsr04.yaml \
#     -p port:=/dev/ttyACM0
# `port` is required and not set here (a guessed serial device may be another device): the
# graphs (config/graphs/*.yaml) give it; the mock: <device_dir>/sonar.
# Live (ros2 param set, acts at once): read_rate_hz, reconnect_*_backoff_s, stale_timeout_s;
# all others read-only.
# Range limits, field of view and variance come from rig.sonar_* (rig.yaml), not from here.
hcsr04:
  ros__parameters:
    baud_rate: 115200                 # nominal on USB-CDC
    period_ms: 60                     # SET_PERIOD sent on every connect (= rig.sonar_cycle_s; min 60)
    temperature_compensation: true    # speed of sound from the board thermometer, else 343.0 m/s
    frame_id: tip_sonar
    read_rate_hz: 100.0               # port polling rate when read_on_data is false;
                                      # with the watcher: a backstop timer at min(this, 25 Hz)
    read_on_data: true                # read the moment bytes arrive (watcher thread)
    stamp_source: receipt             # or board_clock: the frame's board counter on the node clock
    reconnect_min_backoff_s: 0.05     # first retry after an unplug/failed open
    reconnect_max_backoff_s: 0.5      # backoff cap (doubling); a reappearing port is retried at once
    stale_timeout_s: 0.5              # no valid frame this long -> diagnostics WARN
    diagnostics_period_s: 1.0
    autostart: true                   # configure + activate at start (false: a lifecycle manager does)
