"""bagger's simulator side: MuJoCo tasks, experts, and the rclpy bridge to the arbiter."""

__version__ = "0.1.0"

import os as _os

# Headless by default: MuJoCo picks its GL backend when it is first imported.
_os.environ.setdefault("MUJOCO_GL", "egl")
