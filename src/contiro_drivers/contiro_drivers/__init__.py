"""Device protocols and driver nodes: HC-SR04 board, GY-95T IMU, encoder board, Dynamixel bridge."""
