"""ROS messages to numpy and back: PointCloud2 (as objects and serialized), Path and pose messages."""
