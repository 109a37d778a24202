"""The ROS-free core of imagine_node: everything the node decides, in numpy, testable without rclpy.

- :mod:`~gdm_ros.online.track`: the driven track, poses merged by stamp (duplicates, bad poses rejected).
- :mod:`~gdm_ros.online.scheduler`: which stretch of the track is imagined next (lookahead, joining, finish).
- :mod:`~gdm_ros.online.sparse_buffer`: sparse returns waiting for poses, placed by pose and mounting, selected
  near a tile.
- :mod:`~gdm_ros.online.map_store`: the growing map, its remembered cells and its bounded published view.
- :mod:`~gdm_ros.online.reanchor`: rejected poses that agree with each other (relocalisation, clock reset).
- :mod:`~gdm_ros.online.corrections`: moved poses told from duplicates, and how a tile follows (its rigid fit, blended
  into the track's correction at its seams).
- :mod:`~gdm_ros.online.transforms`: quaternions, roll-pitch-yaw and 4x4 transforms (no tf2 here).
- :mod:`~gdm_ros.online.session`: the four composed into one thread-safe object the node feeds.
- :mod:`~gdm_ros.online.jobs`: what the session hands out (tile jobs, map updates, corrections followed).
- :mod:`~gdm_ros.online.density`: the densest map whose generation fits in memory with the node's tiles.
- :mod:`~gdm_ros.online.worker`: the thread that owns the model and imagines the due tiles of a session.

May import: errors, config, voxels, io, stage1, stage2, pipeline, training
"""
