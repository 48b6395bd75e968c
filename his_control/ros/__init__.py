"""Thin ROS 2 nodes: message conversion, parameter declaration, safe actions on errors."""
