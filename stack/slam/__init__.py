"""Pose-graph SLAM on the robot's own range sensors (sonar + IR), or a lidar when fitted."""
