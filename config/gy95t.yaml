# GY-95T IMU driver (contiro_drivers/gy95t_node). Load after config/rig.yaml:
#   gy95t_node --ros-args --params-file config/rig.yaml --params-file config/gy95t.yaml \
#     -p port:=/dev/ttyUSB1
# `port` is required and not set here (a guessed serial device may be another device): the
# graphs (config/graphs/*.yaml) give it; the mock: <device_dir>/gy95t.
# Live (ros2 param set, acts at once): read_rate_hz, reconnect_*_backoff_s, stale_timeout_s,
# config_timeout_s, quaternion_tolerance, orientation_stddev_rad; all others read-only.
# Output rate (reg 0x02) = rig.imu_rate_hz; covariances from rig.imu_*_accuracy_* (REP 145).
gy95t:
  ros__parameters:
    baud_rate: 115200                 # module default (from code; no datasheet)
    accel_range_idx: 1                # reg 0x07 bits 3:2: +-4 g (0.0012 m/s^2 per LSB)
    gyro_range_idx: 1                 # reg 0x07 bits 1:0: +-500 deg/s (2.7e-4 rad/s per LSB)
    mag_range_idx: 0                  # reg 0x07 bits 5:4 (magnetometer not published)
    horizontal_mount: true            # reg 0x07 bit 7
    calibrate_on_start: false         # accel/gyro calibration (05 57) after every connect
    calibration_duration_s: 7.0       # nothing published while calibrating
    save_settings: false              # save (05 55) after configuring
    config_timeout_s: 0.5             # re-send commands the module has not echoed
    require_config_echo: true         # publish only after the range command was echoed
    orientation_source: quaternion    # quaternion | none (orientation_covariance[0] = -1)
    orientation_stddev_rad: 0.0       # 0.0 = unknown (zero covariance, REP 145)
    quaternion_tolerance: 0.05        # accept | |q| - 1 | up to this
    frame_id: tip_imu
    read_rate_hz: 250.0               # port polling rate when read_on_data is false;
                                      # with the watcher: a backstop timer at min(this, 25 Hz)
    read_on_data: true                # read the moment bytes arrive (watcher thread)
    reconnect_min_backoff_s: 0.05
    reconnect_max_backoff_s: 0.5
    stale_timeout_s: 0.2
    diagnostics_period_s: 1.0
    autostart: true                   # configure + activate at start (false: a lifecycle manager does)
