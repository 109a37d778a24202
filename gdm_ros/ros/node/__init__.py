"""imagine_node: the rclpy node and its glue (parameters, QoS, spinning, what it publishes and journals).

The node's decisions are in :mod:`gdm_ros.online`; this package only turns messages into numpy and back, and
owns the threads.
"""
