"""The map journal, without ROS: every tile imagine_node publishes appended to a rosbag2 (mcap) folder, and
restored at start.

- :mod:`~gdm_ros.online.journal.map_journal`: the API (numpy in, numpy out) and the writer.
- :mod:`~gdm_ros.online.journal.journal_format`: the file format and the reader that finds where a crash cut a file.
- :mod:`~gdm_ros.online.journal.journal_cells`: the tile message and the cells and stations messages beside it.
- :mod:`~gdm_ros.online.journal.journal_schema`: what the files declare to ROS tools (schema text, QoS, type hash).

imagine_node's side, which converts its messages, is :mod:`gdm_ros.ros.node.journal`.
"""
