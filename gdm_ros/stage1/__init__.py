"""Stage 1 of the method (paper Sec. III-C): where the groups go, from the path alone.

The path resampled by arc length (:mod:`.paths`), one centroid per cell along its normals out to the width w
(:mod:`.corridor`), the points of a map split into those groups (:mod:`.grouping`, the same for training and
generation), the road under every pass of a drive (:mod:`.driven_road`) and the volume the vehicle swept, kept free
(:mod:`.free_space`). numpy only, no torch.

May import: errors, config, voxels
"""
