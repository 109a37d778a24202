"""The map journal: every published tile appended to a rosbag2 mcap file, and restored at start."""
