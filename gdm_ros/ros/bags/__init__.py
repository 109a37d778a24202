"""rosbag2 bags: reading and writing (rosbags), KITTI-360 to bag, the replayer and the demo bag."""
