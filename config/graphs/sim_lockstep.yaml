# The sim graph in lockstep: the mock steps its clock one control period (10 ms) per bus
# cycle of the bridge (goal write, then state read) and publishes /clock; every node runs on
# that clock (use_sim_time). The simulated rig then sees the same timing whether the machine
# is fast, slow or busy; a run slower than the stack lowers the real-time factor instead of
# the tracking. The sensor boards' frames are stamped from their board clocks: a receipt stamp
# depends on whether the driver took the step's /clock before the frame's bytes, a race.
# See docs/mock_hardware.md, "Lockstep".
name: sim_lockstep
description: sim.yaml in lockstep on sim time (the mock waits for each bridge cycle)
nodes:
  - name: mock_hardware
    package: contiro_mock_hardware
    executable: mock_hardware_node
    params: [rig.yaml, mock_hardware.yaml]
    parameters:
      use_sim_time: true
      publish_clock: true
      lockstep: true
      interface: serial
      device_dir: /tmp/contiro
    ready: [/mock/tip_pose]
  - name: dynamixel_bridge
    package: contiro_drivers
    executable: dynamixel_bridge
    params: [rig.yaml, dynamixel_bridge.yaml]
    parameters: {use_sim_time: true, lockstep: true, port: /tmp/contiro/dynamixel}
    ready: [/servo/joint_states]
    safe_stop: true
  - name: gy95t
    package: contiro_drivers
    executable: gy95t_node
    params: [rig.yaml, gy95t.yaml]
    parameters: {use_sim_time: true, port: /tmp/contiro/gy95t}
    ready: [/tip/imu]
  - name: hcsr04
    package: contiro_drivers
    executable: hcsr04_node
    params: [rig.yaml, hcsr04.yaml]
    parameters: {use_sim_time: true, stamp_source: board_clock, port: /tmp/contiro/sonar}
    ready: [/tip/range]
  - name: encoder
    package: contiro_drivers
    executable: encoder_node
    params: [rig.yaml, encoder.yaml]
    parameters: {use_sim_time: true, stamp_source: board_clock, port: /tmp/contiro/encoders}
    ready: [/encoders/joint_states]
  - name: observer
    package: contiro_perception
    executable: observer_node
    params: [rig.yaml, observer.yaml]
    parameters: {use_sim_time: true}
    ready: [/arm/state, /obstacles/odom]
  - name: replanner
    package: contiro_planner
    executable: replanner_node
    params: [rig.yaml, replanner.yaml]
    # each plan starts 30 ms of sim time after its cycle (the solve charged to the sim clock,
    # not the wall time it took); the controller follows the previous plan until then
    parameters: {use_sim_time: true, plan_stamp: fixed, fixed_solve_time_s: 0.03}
    nice: 10  # off the 100 Hz path: the controller follows the last plan while this one waits
    ready: [/planner/reference]
  - name: controller
    package: contiro_control
    executable: controller_node
    params: [rig.yaml, controller.yaml]
    # plans come stamped up to the replanner's 30 ms charge ahead: not a clock out of sync
    parameters: {use_sim_time: true, clock_skew_warn_s: 0.05}
    ready: [/servo/command]
