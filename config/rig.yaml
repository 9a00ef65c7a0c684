# Physical constants of the contiro rig, loaded by every node:
#   <exe> --ros-args --params-file config/rig.yaml --params-file config/<node>.yaml
# and by the ROS-free core through contiro_model.rig.load_rig().
# Units are in every key name (SI). Floats carry a dot so ROS loads them as doubles.
# "paper" = the seed paper, Sec. 3.1; "assumed" = not given by the paper, chosen by us
# (see docs/model.md for the reasoning); "facts" = docs/hardware.md.
/**:
  ros__parameters:
    rig:
      # --- arm (paper) ---
      arm_length_m: 0.6                 # paper: total length 600 mm
      disk_count: 12                    # paper: 12 aluminium disks
      disk_diameter_m: 0.03             # paper: 30 mm disks
      disk_mass_kg: 0.01                # assumed: 30 mm x 5 mm aluminium disk ~ 9.5 g
      backbone_mass_kg: 0.03            # assumed: central steel spring, lumped on the disks
      cable_hole_radius_m: 0.012        # assumed: routing holes 12 mm from the disk centre
      cable_angles_rad: [0.0, 1.5707963267948966, 3.141592653589793, 4.71238898038469]  # paper: 4 cables 90 deg apart
      spring_axial_stiffness_n_per_m: 50.0   # paper: backbone spring stiffness 50 N/m (axial)
      bending_stiffness_nm_per_rad: 1.5      # assumed: CC bending stiffness EI/L of spring + disks
      bending_damping_nms_per_rad: 0.05      # assumed: structural damping of the backbone
      max_bending_rad: 1.5707963267948966    # paper: +-90 deg bending
      payload_kg: 0.05                  # default tip payload; paper allows 0-5 kg
      payload_max_kg: 5.0               # paper: payload 0-5 kg
      gravity_m_s2: [0.0, 0.0, -9.80665]     # in the world (= arm base) frame; arm points up (+z)
      # --- first flexible bending mode (assumed; plant only, see docs/mock_hardware.md) ---
      flex_mode_frequency_hz: 6.0
      flex_mode_damping_ratio: 0.03
      # --- cables and servos (paper + facts) ---
      pulley_radius_m: 0.012            # assumed: cable spool on the MX-64 horn
      cable_pretension_n: 2.0           # assumed: minimum tension kept on every cable
      cable_stiffness_n_per_m: 20000.0  # assumed: Dyneema cable, 0.6 m, ~1 mm
      cable_friction_coefficient: 0.05  # assumed: capstan-like friction in the disk holes
      servo_count: 4
      servo_ids: [1, 2, 3, 4]
      servo_torque_limit_nm: 6.0        # paper/facts: MX-64 stall torque 6.0 N m at 12 V
      servo_actuation: position         # what /servo/command sets: position (goal angle) | torque
                                        # (goal effort); the controller and the bridge both use it
      servo_resolution_rad: 0.0015339807878856412   # paper/facts: 0.088 deg = 2 pi / 4096
      servo_response_time_s: 0.01       # paper: <= 10 ms
      servo_max_speed_rad_s: 6.5973445725385655     # facts: 63 rpm no-load at 12 V
      # --- tip sensors (paper + facts) ---
      sonar_min_range_m: 0.02           # paper/facts: HC-SR04 2-400 cm
      sonar_max_range_m: 4.0
      sonar_accuracy_m: 0.003           # paper/facts: +-3 mm
      sonar_field_of_view_rad: 0.2617993877991494   # facts: 15 deg measuring angle
      sonar_cycle_s: 0.06               # facts: >= 60 ms measurement cycle
      imu_rate_hz: 100.0                # paper: GY-95T sampling 100 Hz
      imu_gyro_accuracy_rad_s: 0.0008726646259971648  # paper: +-0.05 deg/s
      imu_accel_accuracy_m_s2: 0.00980665            # paper: +-0.001 g
      encoder_bits: 12                  # paper: 12-bit absolute encoders
      # --- control and planning (paper) ---
      control_rate_hz: 100.0            # paper: control frequency 100 Hz
      mpc_horizon_steps: 10             # paper: N = 10
      mpc_step_s: 0.05                  # paper: dt = 0.05 s
      ritsmc_sliding_gain: 5.0          # paper: RITSMC sliding gain 5.0
      ado_observer_gain: 10.0           # paper: ADO observer gain 10
      # --- obstacles and workspace (paper) ---
      static_obstacle_diameter_m: 0.05  # paper: static obstacle 50 mm
      slider_max_speed_m_s: 0.5         # paper: slider <= 0.5 m/s
      slider_accuracy_m: 0.0001         # paper: +-0.1 mm
      workspace_min_m: [-0.25, -0.25, 0.0]   # paper: 500 x 500 x 600 mm, centred on the base
      workspace_max_m: [0.25, 0.25, 0.6]
