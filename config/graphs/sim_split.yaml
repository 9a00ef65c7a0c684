# The sim graph split over two computers (docs/architecture.md, "Two computers"):
#   rig          the computer wired to the arm: the mock (standing in for the rig's ports), the
#                drivers, the bridge, the observer and the controller (the 100 Hz path);
#   workstation  the replanner (and the recorder and viewers a user starts beside it).
# On each host, with the same ROS_DOMAIN_ID:
#   contiro up sim_split --host rig --peer WORKSTATION_IP
#   contiro up sim_split --host workstation --peer RIG_IP
# Discovery stays on loopback plus the named peer (ROS_STATIC_PEERS): no multicast on the lab
# network. test/integration/test_two_host.py runs it on two network namespaces.
name: sim_split
description: "sim.yaml on two hosts (rig: mock, drivers, bridge, observer, controller; workstation: replanner)"
nodes:
  - name: mock_hardware
    host: rig
    package: contiro_mock_hardware
    executable: mock_hardware_node
    params: [rig.yaml, mock_hardware.yaml]
    parameters: {interface: serial, device_dir: /tmp/contiro}
    ready: [/mock/tip_pose]
  - name: dynamixel_bridge
    host: rig
    package: contiro_drivers
    executable: dynamixel_bridge
    params: [rig.yaml, dynamixel_bridge.yaml]
    parameters: {port: /tmp/contiro/dynamixel}
    ready: [/servo/joint_states]
    safe_stop: true
  - name: gy95t
    host: rig
    package: contiro_drivers
    executable: gy95t_node
    params: [rig.yaml, gy95t.yaml]
    parameters: {port: /tmp/contiro/gy95t}
    ready: [/tip/imu]
  - name: hcsr04
    host: rig
    package: contiro_drivers
    executable: hcsr04_node
    params: [rig.yaml, hcsr04.yaml]
    parameters: {port: /tmp/contiro/sonar}
    ready: [/tip/range]
  - name: encoder
    host: rig
    package: contiro_drivers
    executable: encoder_node
    params: [rig.yaml, encoder.yaml]
    parameters: {port: /tmp/contiro/encoders}
    ready: [/encoders/joint_states]
  - name: observer
    host: rig
    package: contiro_perception
    executable: observer_node
    params: [rig.yaml, observer.yaml]
    ready: [/arm/state, /obstacles/odom]
  - name: controller
    host: rig
    package: contiro_control
    executable: controller_node
    params: [rig.yaml, controller.yaml]
    ready: [/servo/command]
  - name: replanner
    host: workstation
    package: contiro_planner
    executable: replanner_node
    params: [rig.yaml, replanner.yaml]
    nice: 10  # as in sim.yaml (the two namespaces of the two-host test share one machine)
    ready: [/planner/reference]
