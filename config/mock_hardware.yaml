# mock_hardware_node: the simulated rig (see docs/mock_hardware.md).
mock_hardware:
  ros__parameters:
    interface: serial            # serial: emulated ports under device_dir; topics: no serial layer
    device_dir: /tmp/contiro     # required: pty symlinks dynamixel, gy95t, sonar, encoders
    dynamixel_model: 311         # 310 = Protocol 1.0 firmware, 311 = 2.0 firmware
    physics_step_s: 0.001        # 1 kHz fixed-step plant
    real_time_factor: 1.0
    max_catch_up_s: 0.05         # most sim time one physics pass may add; a later pass slows the
                                 # sim clock (reported on /diagnostics) instead of bursting
    slow_real_time_fraction: 0.8 # warn when the measured factor falls below this x the target
    publish_clock: false
    lockstep: false              # true in sim_lockstep.yaml: one 10 ms step per bridge bus cycle
    lockstep_period_s: 0.01      # sim time per bus cycle (the control period)
    lockstep_timeout_s: 0.5      # wall time a step waits for the cycle before it goes anyway
                                 # (a slow or busy machine must never reach it)
    physics: mujoco              # mujoco: the 12-disk chain with tendons and contacts (the graph's
                                 # default since stop 24, docs/mock_hardware.md §7.5); cc: the
                                 # constant-curvature plant (the controllers' own model)
    flex_mode: true              # cc plant: first flexible bending mode on
    seed: 0
    truth_rate_hz: 50.0          # /mock/* ground truth; 100 Hz costs ~6 % of a core more (bench_graph)
    sensor_rate_hz: 100.0        # topic interface only
    camera_rate_hz: 30.0         # noisy obstacle positions on /camera/obstacles
    camera_noise_m: 0.002
    line_baud:                   # sensor line rates: the `noise` fault sends baud / 10 B/s
      gy95t: 115200              # match the drivers' baud_rate (config/gy95t.yaml, ...)
      sonar: 115200
      encoders: 115200
    scenario:
      # The paper's O-path set-up: a 50 mm static post just outside the 0.2 m tip circle and a
      # 50 mm ball on a slider crossing the circle at tip height (x = 0.1 m, clear of the straight arm).
      static_ids: [static_0]
      static_kinds: [cylinder]
      static_positions_m: [0.26, 0.0, 0.0]
      static_diameters_m: [0.05]
      slider_ids: [slider_0]
      # origin xyz, axis xyz, s_min, s_max, speed [m/s], start s, start time [s]
      slider_values: [0.1, 0.0, 0.55, 0.0, 1.0, 0.0, -0.25, 0.25, 0.1, -0.25, 0.0]
      slider_profiles: [back_and_forth]
      initial_u: [0.0, 0.0]
