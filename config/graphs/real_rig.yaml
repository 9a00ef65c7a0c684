# The real rig. Ports are the udev names recommended in README.md (rig checklist).
name: real_rig
description: the rig's servos, IMU and sensor boards; observer, STO-MPC, ADO-RITSMC
nodes:
  - name: dynamixel_bridge
    package: contiro_drivers
    executable: dynamixel_bridge
    lifecycle: managed  # contiro up configures + activates it; on stop deactivates it first (torque off)
    params: [rig.yaml, dynamixel_bridge.yaml]
    rt_priority: 27
    parameters: {port: /dev/ttyUSB0}
    ready: [/servo/joint_states]
    safe_stop: true
  - name: gy95t
    package: contiro_drivers
    executable: gy95t_node
    lifecycle: managed  # contiro up configures + activates it
    params: [rig.yaml, gy95t.yaml]
    parameters: {port: /dev/ttyUSB1}
    ready: [/tip/imu]
  - name: hcsr04
    package: contiro_drivers
    executable: hcsr04_node
    lifecycle: managed  # contiro up configures + activates it
    params: [rig.yaml, hcsr04.yaml]
    parameters: {port: /dev/ttyACM0}
    ready: [/tip/range]
  - name: encoder
    package: contiro_drivers
    executable: encoder_node
    lifecycle: managed  # contiro up configures + activates it
    params: [rig.yaml, encoder.yaml]
    rt_priority: 28
    parameters: {port: /dev/ttyACM1}
    ready: [/encoders/joint_states]
  - name: observer
    package: contiro_perception
    executable: observer_node
    params: [rig.yaml, observer.yaml]
    rt_priority: 29
    ready: [/arm/state, /obstacles/odom]
  - name: replanner
    package: contiro_planner
    executable: replanner_node
    params: [rig.yaml, replanner.yaml]
    nice: 10  # off the 100 Hz path: the controller follows the last plan while this one waits
    ready: [/planner/reference]
  - name: controller
    package: contiro_control
    executable: controller_node
    params: [rig.yaml, controller.yaml]
    rt_priority: 30  # SCHED_FIFO where permitted (docs/architecture.md)
    ready: [/servo/command]
