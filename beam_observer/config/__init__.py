"""The parameter schema and settings: ROS-free, built on the core only."""
