# replanner_node: STO-MPC (or the GO-MPC / APF-MPC baselines) in a receding horizon.
replanner:
  ros__parameters:
    planner: sto_mpc            # sto_mpc | go_mpc | apf_mpc
    replan_rate_hz: 20.0        # paper: 10-100 Hz
    blend_s: 3.0                # smooth approach from the start pose to the task path [s]
    start_delay_s: 1.0          # wait after the first /arm/state before moving [s]
    path_topic: ''              # a nav_msgs/Path task instead of task.* ('' = use task.*)
    state_timeout_s: 0.2
    clock_skew_warn_s: 0.02          # WARN when /arm/state's stamps look this far off this clock [s]
    plan_stamp: publish              # publish | measured | fixed: when a plan starts
    fixed_solve_time_s: 0.01         # plan_stamp fixed: solve time charged to every plan [s]
    rejoin_gap_s: 0.5           # planning resumes after a longer gap: re-approach the task over
                                # blend_s from the measured pose (the arm sprang back meanwhile)
    obstacle_timeout_s: 5.0
    obstacles:
      ids: [static_0, slider_0]
      radii_m: [0.025, 0.025]   # 50 mm obstacles (paper)
      kinds: [cylinder, sphere] # the post is a vertical cylinder (odom gives its axis foot)
      cylinder_height_m: 0.6
    samples: 1024               # K (nominal)
    nlp_solver: ipopt           # go_mpc / apf_mpc: ipopt | sqp_rti (one qpOASES QP per cycle)
    min_samples: 128            # anytime budget: K shrinks towards this when solves run long
    solve_budget_fraction: 0.5  # ... to keep a solve within this fraction of the period
    horizon_steps: 20           # 1 s at dt = 0.05 s: sees the 0.1 m/s slider early enough to
                                # straighten out of its way (paper: horizon 1-5 s; its N = 10)
    step_s: 0.0                 # 0 = rig.mpc_step_s (paper dt = 0.05 s)
    confidence: 0.95            # chance-constraint level (paper: 95-99 %)
    safety_distance_m: 0.03     # arm surface to obstacle surface [m], on top of the chance margin:
                                # covers the tracking error's peaks (MaxAE ~13 mm) and a degraded
                                # loop under faults (docs/safety.md); 0.01 left 12-34 mm
    seed: 0
    # Dynamics the plans may ask of this arm. The O path needs |du| ~ 0.2 rad/s; the servos could
    # spin ~3 rad/s in bending-vector terms, far more than the position loop and the flexible
    # backbone follow without exciting the arm mode (docs/planner.md, docs/control.md).
    joint_speed_limit_rad_s: 0.8
    noise_std_rad_s2: 1.0
    tip_accel_limit_m_s2: 1.0
    # Plan from the previous plan while the measured state is within this of it (else from the
    # measured state): re-anchoring at a 10-150 ms old measurement each cycle delays the reference
    # itself and hides the tracking error from the controller (docs: replanner_node._plan_start).
    anchor_tolerance_rad: 0.06
    task:
      kind: o                   # o: the paper's O-shaped path; v: the V-shaped path
      o_radius_m: 0.2
      o_period_s: 20.0
      o_centre_xy_m: [0.0, 0.0]
      o_revolutions: 1.0
      v_start_xy_m: [-0.15, 0.15]
      v_vertex_xy_m: [0.0, -0.1]
      v_end_xy_m: [0.15, 0.15]
      v_leg_duration_s: 5.0
