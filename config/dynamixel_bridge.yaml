# dynamixel_bridge: the 4 MX-64 servos <-> /servo/command, /servo/joint_states (docs in the
# node's module docstring). Servo IDs and the torque limit come from rig.yaml
# (rig.servo_ids, rig.servo_torque_limit_nm).
dynamixel_bridge:
  ros__parameters:
    port: /dev/ttyUSB0           # U2D2 / USB2Dynamixel; the mock: <device_dir>/dynamixel
    baud: 1000000                # must be a dynamixel_sdk rate and match the servos' Baud Rate
    protocol: 2                  # 2 = MX-64(2.0) firmware (model 311); 1 = Protocol 1.0 (310)
    mode: position               # must match controller actuation (position: rad -> goal position;
                                 # torque: effort N m -> goal current)
    cycle_rate_hz: 100.0         # 100..500 Hz (= control rate); one sync write + one read per cycle
    command_timeout_s: 0.1       # no valid /servo/command for this long -> safe_state
    safe_state: torque_off       # torque_off | hold (hold the present angle); also on shutdown
    bus_error_tolerance_s: 0.2   # failed reads tolerated this long, then close and reconnect
    reconnect_period_s: 0.25     # reopen attempts while the port is gone
    enable_on_start: true        # operator enable at start (torque still waits for a command)
    torque_constant_nm_per_a: 1.4634146341463414   # derived: 6.0 N m / 4.1 A (stall, 12 V)
    latency_timer_ms: -1.0       # < 0: read the ttyUSB latency_timer (SDK 16 ms when none)
