"""Point-cloud file formats: PLY (:mod:`gdm_ros.io.ply`, read and write) and PCD (:mod:`gdm_ros.io.pcd`, read).

Imported absolutely (``gdm_ros.io``), so it never shadows the standard library's :mod:`io`.

May import: errors
"""
