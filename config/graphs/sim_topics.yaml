# The graph against the mock in topic mode: no serial layer, no drivers (fast tests).
name: sim_topics
description: mock rig publishing the driver topics itself; observer, STO-MPC, ADO-RITSMC
nodes:
  - name: mock_hardware
    package: contiro_mock_hardware
    executable: mock_hardware_node
    params: [rig.yaml, mock_hardware.yaml]
    parameters: {interface: topics}
    ready: [/mock/tip_pose, /servo/joint_states]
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
