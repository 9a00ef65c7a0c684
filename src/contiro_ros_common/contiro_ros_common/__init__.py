"""Shared rclpy helpers: QoS profiles, rig parameter declaration, diagnostics, node main idiom, process control."""
