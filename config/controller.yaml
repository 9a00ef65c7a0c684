# controller_node: ADO-RITSMC (or the FNTSMC baseline) at the rig's 100 Hz control rate.
# See docs/control.md (Sec. 11: actuation and tuning on the mock). Floats carry a dot.
controller:
  ros__parameters:
    # Live parameters (ros2 param set) take effect on the next cycle; the others (controller,
    # rate_hz, trigger, cables_preloaded) are fixed at start. docs/control.md, parameters.
    controller: ado_ritsmc         # REQUIRED: ado_ritsmc | fntsmc (baseline, same actuation path)
    # What /servo/command carries (position | torque) is rig.servo_actuation in rig.yaml, the
    # one value the controller and the bridge share.
    spring_anchor: measured        # measured | reference (cable spring toward u_ref, see docs)
    rate_hz: 100.0                 # paper: servo commands at 100 Hz
    trigger: state                 # state: run on each fresh /arm/state (least latency); timer
    stale_timeout_s: 0.2           # /arm/state older than this -> safe hold (20 missed samples)
    state_age_soft_periods: 2.0    # state age (now - sample stamp) up to this many periods: full law
    state_age_hard_s: 0.05         # ... blended linearly to the safe-hold command up to this age;
                                   # at or above it the state is not acted on (safe hold)
    reference_timeout_s: 0.5       # last /planner/reference older than this -> safe hold: 10
                                   # missed 20 Hz replans, while the 1 s plan still has 0.5 s
                                   # left (replanner horizon_steps 20 x 0.05 s); 0 = never
    reference_clock: shared        # shared: plans sampled at their stamps (one host, or hosts in
                                   # sync); estimated: a split graph on unsynchronised clocks
    clock_skew_warn_s: 0.02        # WARN when the plans' stamps look this far off this clock [s]
    input_loss_stop_s: 0.5         # held this long for stale /arm/state or /planner/reference:
                                   # stop /servo/command (the bridge's command timeout takes over)
    imu_timeout_s: 0.05            # older tip IMU samples are not fed to the vibration term
    use_imu: true
    latency_compensation: true     # predict /arm/state to now: u + age * du (age from the stamp)
    latency_compensation_max_s: 0.03  # at most this age is extrapolated (load spikes: 50-200 ms)
    blend_s: 0.5                   # bumpless (re)start: reference blended from the measured pose
    blend_max_speed_rad_s: 0.5     # ... over at least 1.875 x distance / this: a restart far from
                                   # the plan (the arm sprung back while the torque was off) is slow
    command_slew_rad_s: 6.0        # position actuation: published servo angles move at most this
                                   # fast (MX-64 no-load 6.6 rad/s); tracking: p99 3.95 rad/s
    command_restart_slew_rad_s: 1.0  # ... and after every (re)start of the output at most this,
                                   # from the present angles (/servo/joint_states), until the
                                   # commands reach the law's (slack taken up gently;
                                   # docs/control.md, servo angle limits)
    servo_state_wait_s: 5.0        # ... starting from the present angles (/servo/joint_states): wait
                                   # this long for them, then start from the hold [s]
    estop_action: zero_effort      # zero_effort | hold. hold: the safe hold at the pose at the
                                   # e-stop (angles or torques per rig.servo_actuation);
                                   # zero_effort: torques 0 in torque actuation, NO command in
                                   # position actuation (the bridge turns the torque off itself)
    cables_preloaded: true         # the mock's cables carry the pretension at the contract angle
    measurement_filter: lowpass    # lowpass | notch | none (on /arm/state before the law)
    filter_frequency_hz: 15.0      # 2nd-order Butterworth: -8 dB at 25 Hz, -21 dB at 33 Hz
    filter_q: 0.7071067811865476
    filter_lead: true              # u_c = u_f + tau_g du_f (tau_g = 15 ms group delay at 15 Hz)
    gains:
      ado_ritsmc:                  # = RitsmcGains.conservative() (measured on the mock)
        c1: 225.0
        c2: 30.0
        k1: 11.25
        k2: 3.75
        terminal_ratio: 1.6666666666666667
        reaching_linear_gain: 10.0
        sliding_gain: -1.0         # < 0: rig.ritsmc_sliding_gain (paper 5.0)
        observer_gain: -1.0        # < 0: rig.ado_observer_gain (paper 10)
        adapt_step: 20.0
        adapt_leakage_per_s: 0.5
        phi_max: 200.0
        lambda_a: 1.0
        reaching_horizon_s: 0.3
        vibration_damping_n_s_per_m: 0.5
        vibration_highpass_hz: 1.0
        vibration_integrator_hz: 1.0
      fntsmc:
        k1: 1.0
        k2: 0.05
        g1: 2.0
        g2: 1.6666666666666667
        eta1: 20.0
        eta2: 30.0
