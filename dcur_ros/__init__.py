"""dcur-ros: DCUR (data curricula for teaching via samples with RL) as a ROS 2 system.

This package is the library: it never imports rclpy. The ROS nodes in `nodes/`
move messages and call into it.
"""

__version__ = "0.1.0"
