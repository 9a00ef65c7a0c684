"""Graph launcher, rosbag2 record and replay, the demo run and its report."""
