# observer_node: arm state + obstacle estimates (see docs/perception.md).
#   observer_node --ros-args --params-file config/rig.yaml --params-file config/observer.yaml
# Matches the mock scenario of config/mock_hardware.yaml: static post static_0 (cylinder,
# d = 50 mm) and slider_0 (ball, d = 50 mm) on a rail along y at z = 0.55 m, 0.1 m/s back and
# forth (instantaneous reversals every 5 s) on the rail x = 0.1 m. Floats carry a dot.
observer:
  ros__parameters:
    estimator: super_twisting        # super_twisting | kalman | finite_difference
    publish_rate_hz: 50.0            # /obstacles/odom (one message per obstacle per cycle; >= 20 Hz)
    markers_rate_hz: 10.0
    stale_timeout_s: 0.5             # inputs stamped older than now - this are rejected
    max_future_s: 0.1                # ... and newer than now + this
    obstacle_timeout_s: 2.0          # WARN on /diagnostics when an obstacle coasts longer
    input_timeout_s: 0.25            # an input silent this long is reported on /diagnostics
    obstacles:                       # the scene: ids, kinds, radii_m and dynamic are required
      ids: [static_0, slider_0]      # = child_frame_id of /camera/obstacles
      kinds: [cylinder, sphere]
      radii_m: [0.025, 0.025]
      dynamic: [false, true]
      # per dynamic obstacle: rail point xyz [m], direction xyz
      rail_values: [0.1, 0.0, 0.55, 0.0, 1.0, 0.0]
      rail_floor_variance_m2: 1.0e-8
      cylinder_height_m: 0.6
    camera:
      enabled: true
      topic: /camera/obstacles
      noise_m: 0.002                 # the mock camera's 2 mm (1 sigma)
    sonar:
      enabled: true
      mount_offset_m: [0.0, 0.0, 0.0]
      mount_axis: [0.0, 0.0, 1.0]    # along the backbone tangent at the tip
      association_gate_chi2: 21.107513
    tf:                              # the frame tree (docs/architecture.md, "Frames")
      enabled: true                  # on /tf, /tf_static where tf2_msgs is installed
      rate_hz: 30.0                  # base_link -> tip
    # estimator tuning shared by the kinds
    gate_chi2: 21.107513             # chi^2_3(0.9999)
    max_consecutive_rejections: 5     # re-init quickly after a slider reversal (~0.17 s)
    initial_velocity_std_m_s: 0.1
    max_coast_s: 60.0
    coast_accel_psd_m2_s3: 0.0001    # STO / FD covariance growth while coasting
    residual_tau_s: 0.5
    velocity_std_floor_m_s: 0.0001
    super_twisting:
      lipschitz_bound_m_s2: 0.3      # noise ~sqrt(L eps); reversals are caught by the re-init
      static_lipschitz_bound_m_s2: 0.02
    kalman:
      accel_psd_m2_s3: 0.001
      static_accel_psd_m2_s3: 1.0e-6
    finite_difference:
      cutoff_hz: 0.5
      static_cutoff_hz: 0.1
    arm:
      source: encoders               # encoders | servo | blend; encoders see the true bending,
                                     # servo angles also see cable stretch (~0.03 rad here)
      encoder_weight: 0.5            # blend only
      imu_weight: 0.0
      lipschitz_bound_rad_s2: 20.0
      encoder_pulley_radius_m: 0.0   # 0: the rig's pulley radius
      encoder_offsets_rad: [0.0, 0.0, 0.0, 0.0]
      max_source_age_s: 0.05
      fallback_timeout_s: 0.05       # calibrated servo angles after 0.05 s without encoders
      max_coast_s: 0.05              # extrapolate u + dt du at most this long, then hold
      max_publish_coast_s: 0.1       # no sample this long: /arm/state ends (controller holds)
      servo_calibration: true        # servo bending corrected to G u_s + b (fit on the
                                     # encoders); the mock's servo side over-reads by ~40 %
      calibration_time_constant_s: 30.0
      calibration_max_residual_rad: 0.03   # fit worse than this: no servo fallback
      calibration_min_pairs: 200     # 2 s of paired 100 Hz samples before it is trusted
