"""Synthetic street worlds in KITTI-360 layout.

The generator is the project's stand-in for KITTI-360: a drive (a real KITTI odometry path shape or a procedural
one, :mod:`.path_shapes`), a procedural street scene of analytic primitives along it (:mod:`.scene`), a simulated
roof LiDAR ray-cast against the scene (:mod:`.lidar`), and a writer of the complete KITTI-360 folder layout
(:mod:`.world`, which holds the drive recipes and splits). Streets come in styles (:mod:`.styles`), sensors in
profiles (:mod:`.profiles`). :mod:`.stats` and :mod:`.plots` describe what came out.
"""
