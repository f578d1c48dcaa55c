"""The ROS 2 layer: everything that imports rclpy or ROS messages (nodes, runner, bags, demo)."""
