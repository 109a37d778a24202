"""Training the stage-2 network on ground-truth block maps, and the one checkpoint reader and writer.

- :mod:`.crops`: the groups of every block map and the noised batches of training crops drawn from them.
- :mod:`.loop`: :func:`~.loop.train`, the optimiser steps, logs and periodic saves of one run.
- :mod:`.state`: what a run is and saves, so that a resumed run continues exactly.
- :mod:`.averaging`: the moving average of the trained weights that a checkpoint ships.
- :mod:`.distributed`: several GPUs under ``torchrun`` (ranks, process group, DistributedDataParallel).
- :mod:`.checkpoints`: the one checkpoint reader and writer (weights, config, meta, resume state).

May import: errors, config, voxels, provenance, stage1, stage2
"""
