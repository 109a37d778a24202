"""Datasets: KITTI-360 and KITTI odometry readers, 150 m block maps, and a synthetic street world.

Real KITTI-360 and the synthetic worlds of :mod:`gdm_ros.datasets.synth` share one on-disk layout, so one reader
(:class:`gdm_ros.datasets.kitti360.Kitti360Drive`) and one block builder (:mod:`gdm_ros.datasets.blocks`) serve
both.

May import: errors, config, voxels, io, stage1, metrics
"""
