# dynamixel_bridge: the 4 MX-64 servos <-> /servo/command, /servo/joint_states (docs in the
# node's module docstring). Servo IDs, the torque limit and what /servo/command carries come
# from rig.yaml (rig.servo_ids, rig.servo_torque_limit_nm, rig.servo_actuation).
# `port` is required and deliberately not set here: a guessed serial device on the real rig
# may be another device. The graphs (config/graphs/*.yaml) give it, e.g.
#   dynamixel_bridge --ros-args --params-file config/rig.yaml \
#     --params-file config/dynamixel_bridge.yaml -p port:=/dev/ttyUSB0
# (U2D2 / USB2Dynamixel; the mock: <device_dir>/dynamixel).
# live = may be changed while running (ros2 param set), acts from the next bus cycle.
dynamixel_bridge:
  ros__parameters:
    baud: 1000000                # must be a dynamixel_sdk rate and match the servos' Baud Rate
    protocol: 2                  # 2 = MX-64(2.0) firmware (model 311); 1 = Protocol 1.0 (310)
    cycle_rate_hz: 100.0         # 100..500 Hz (= control rate); one sync write + one read per cycle
    command_timeout_s: 0.1       # live; no valid /servo/command for this long -> the servos keep
                                 # the last goal (position actuation), then safe_state
    keep_last_goal_s: 0.4        # live; ... for this much longer (0: safe_state at the timeout;
                                 # torque actuation: always 0)
    safe_state: torque_off       # live; torque_off | hold (hold the present angle); also on shutdown
    bus_error_tolerance_s: 0.2   # live; failed reads tolerated this long, then close and reconnect
    reconnect_period_s: 0.25     # live; reopen attempts while the port is gone
    autostart: true              # configure + activate at start (false: a lifecycle manager does)
    enable_on_start: true        # activation arms the output (torque still waits for a command);
                                 # after an e-stop release only ~/enable_torque re-arms
    lockstep: false              # true in sim_lockstep.yaml: each command written once, at once,
                                 # and command ages on the node (sim) clock
    torque_constant_nm_per_a: 1.4634146341463414   # derived: 6.0 N m / 4.1 A (stall, 12 V)
    latency_timer_ms: -1.0       # < 0: read the ttyUSB latency_timer (SDK 16 ms when none)
