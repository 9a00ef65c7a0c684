# The real rig split over two computers (docs/architecture.md, "Two computers"): the 100 Hz
# path and every port on the computer wired to the arm, the replanner on a workstation.
# Ports are the udev names recommended in README.md (rig checklist). On each host, with the
# same ROS_DOMAIN_ID and the clocks in sync (chrony):
#   contiro up real_rig_split --host rig --peer WORKSTATION_IP
#   contiro up real_rig_split --host workstation --peer RIG_IP
# or ros2 launch contiro_bringup graph.launch.py graph:=real_rig_split host:=rig
name: real_rig_split
description: "real_rig.yaml on two hosts (rig: bridge, drivers, observer, controller; workstation: replanner)"
nodes:
  - name: dynamixel_bridge
    host: rig
    package: contiro_drivers
    executable: dynamixel_bridge
    lifecycle: managed  # contiro up configures + activates it; on stop deactivates it first (torque off)
    params: [rig.yaml, dynamixel_bridge.yaml]
    rt_priority: 27
    parameters: {port: /dev/ttyUSB0}
    ready: [/servo/joint_states]
    safe_stop: true
  - name: gy95t
    host: rig
    package: contiro_drivers
    executable: gy95t_node
    lifecycle: managed  # contiro up configures + activates it
    params: [rig.yaml, gy95t.yaml]
    parameters: {port: /dev/ttyUSB1}
    ready: [/tip/imu]
  - name: hcsr04
    host: rig
    package: contiro_drivers
    executable: hcsr04_node
    lifecycle: managed  # contiro up configures + activates it
    params: [rig.yaml, hcsr04.yaml]
    parameters: {port: /dev/ttyACM0}
    ready: [/tip/range]
  - name: encoder
    host: rig
    package: contiro_drivers
    executable: encoder_node
    lifecycle: managed  # contiro up configures + activates it
    params: [rig.yaml, encoder.yaml]
    rt_priority: 28
    parameters: {port: /dev/ttyACM1}
    ready: [/encoders/joint_states]
  - name: observer
    host: rig
    package: contiro_perception
    executable: observer_node
    params: [rig.yaml, observer.yaml]
    rt_priority: 29
    ready: [/arm/state, /obstacles/odom]
  - name: replanner
    host: workstation
    package: contiro_planner
    executable: replanner_node
    params: [rig.yaml, replanner.yaml]
    nice: 10  # off the 100 Hz path: the controller follows the last plan while this one waits
    ready: [/planner/reference]
  - name: controller
    host: rig
    package: contiro_control
    executable: controller_node
    params: [rig.yaml, controller.yaml]
    rt_priority: 30  # SCHED_FIFO where permitted (docs/architecture.md)
    ready: [/servo/command]
