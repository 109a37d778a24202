"""Everything in gdm_ros that imports rclpy or ROS message packages: message conversions, QoS, the node, bags.

The rest of gdm_ros is numpy-only and never imports this package (a test enforces it).

May import: anything in gdm_ros (it is the top layer, beside cli, whose error helper it uses)
"""
