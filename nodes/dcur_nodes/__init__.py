"""The ROS side of dcur-ros: thin rclpy nodes that move messages and call `dcur_ros`."""
