"""The console scripts that need no ROS, and their one error helper (:mod:`.common`).

May import: errors, config, voxels, io, metrics, stage1, stage2, pipeline, training, datasets, online, evaluation
"""
