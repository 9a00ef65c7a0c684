# The sim graph with the control path on real-time priorities (SCHED_FIFO), as on a rig PC set
# up for it. The mock stands for hardware with its own microcontrollers, so it ranks first;
# then the loop from the consumer back to the sensor. Needs CAP_SYS_NICE or an rtprio limit;
# without it contiro up warns and runs everything on the normal scheduler (= sim.yaml).
name: sim_rt
description: sim.yaml with SCHED_FIFO priorities on the mock and the 100 Hz control path
nodes:
  - name: mock_hardware
    package: contiro_mock_hardware
    executable: mock_hardware_node
    params: [rig.yaml, mock_hardware.yaml]
    rt_priority: 31
    parameters: {interface: serial, device_dir: /tmp/contiro}
    ready: [/mock/tip_pose]
  - name: dynamixel_bridge
    package: contiro_drivers
    executable: dynamixel_bridge
    params: [rig.yaml, dynamixel_bridge.yaml]
    rt_priority: 27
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
    rt_priority: 28
    parameters: {port: /tmp/contiro/encoders}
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
    rt_priority: 30
    ready: [/servo/command]
