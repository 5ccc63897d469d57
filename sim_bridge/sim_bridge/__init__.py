"""bagger's simulator side: MuJoCo tasks, experts, and the rclpy bridge to the arbiter."""

__version__ = "0.1.0"
