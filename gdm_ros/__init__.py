"""gdm_ros: imagine a 3D point-cloud map around a driven path with a group diffusion model.

The folders follow the method: :mod:`.stage1` (centroids along the path), :mod:`.stage2` (group diffusion),
:mod:`.pipeline` (both, tile by tile: the one generation entry point), :mod:`.training`; around them the node's
ROS-free core (:mod:`.online`), datasets, file formats (:mod:`.io`), the benchmark (:mod:`.evaluation`), the
console scripts (:mod:`.cli`) and everything that imports ROS (:mod:`.ros`). Each folder's ``__init__`` says what
it may import (test/test_layers.py holds the code to it). The flat modules are the leaves every layer shares:

`errors` may import: nothing
`config` may import: errors, config_fields
`config_fields` may import: errors
`voxels` may import: errors
`metrics` may import: errors, voxels, stage1
`provenance` may import: nothing
"""

__version__ = '0.1.0'
