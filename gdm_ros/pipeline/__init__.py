"""Generation: stage 1 then stage 2, chunk by chunk, into one map (the one entry point is :func:`.imagine.imagine`).

:mod:`.chunks` cuts a path into chunks and runs stage 1 on each, :mod:`.imagine` runs stage 2 on them,
:mod:`.assembly` joins the chunks and :mod:`.results` holds what comes out. The node, the CLIs, the benchmark and
the tests all generate through here.

May import: errors, config, voxels, stage1, stage2
"""
