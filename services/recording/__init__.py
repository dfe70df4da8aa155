"""Recordings of a running system in the formats robotics tools read: MCAP with ROS 2 messages."""
