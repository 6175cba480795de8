"""The message contract: topics, QoS, typed records <-> standard ROS 2 messages, bags."""
