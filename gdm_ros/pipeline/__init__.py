"""Generation: stage 1 then stage 2, tile by tile, into one map (the one entry point is :func:`.imagine.imagine`).

:mod:`.tiles` cuts a path into tiles and runs stage 1 on each, :mod:`.imagine` runs stage 2 on them,
:mod:`.assembly` joins the tiles and :mod:`.results` holds what comes out. The node, the CLIs, the benchmark and
the tests all generate through here.

May import: errors, config, voxels, stage1, stage2
"""
