"""Pure numerics and models: no rclpy, no message packages, no clocks, no logging."""
