"""ROS-free numpy core: rig parameters, constant-curvature kinematics, cable map, nominal dynamics, references, metrics."""
