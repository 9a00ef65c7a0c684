# The full graph against the mock rig: emulated serial ports + the real drivers and bridge.
name: sim
description: mock rig on pseudo-terminals, real drivers, observer, STO-MPC, ADO-RITSMC
nodes:
  - name: mock_hardware
    package: contiro_mock_hardware
    executable: mock_hardware_node
    params: [rig.yaml, mock_hardware.yaml]
    parameters: {interface: serial, device_dir: /tmp/contiro}
    ready: [/mock/tip_pose]
  - name: dynamixel_bridge
    package: contiro_drivers
    executable: dynamixel_bridge
    params: [rig.yaml, dynamixel_bridge.yaml]
    parameters: {port: /tmp/contiro/dynamixel}
    ready: [/servo/joint_states]
    safe_stop: true
  - name: gy95t
    package: contiro_drivers
    executable: gy95t_node
    params: [rig.yaml, gy95t.yaml]
    parameters: {port: /tmp/contiro/gy95t}
    ready: [/tip/imu]
  - name: hcsr04
    package: contiro_drivers
    executable: hcsr04_node
    params: [rig.yaml, hcsr04.yaml]
    parameters: {port: /tmp/contiro/sonar}
    ready: [/tip/range]
  - name: encoder
    package: contiro_drivers
    executable: encoder_node
    params: [rig.yaml, encoder.yaml]
    parameters: {port: /tmp/contiro/encoders}
    ready: [/encoders/joint_states]
  - name: observer
    package: contiro_perception
    executable: observer_node
    params: [rig.yaml, observer.yaml]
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
    ready: [/servo/command]
