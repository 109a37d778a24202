"""The console scripts that need no ROS, and their one error helper (:mod:`.common`).

May import: anything but ros
"""
