"""Reading, decoding and writing ROS1/ROS2 bags through ``rosbags`` (no ROS install needed)."""

from mammoth.data.bags.writer import BagWriter

__all__ = ["BagWriter"]
