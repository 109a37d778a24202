"""The benchmark of the paper's Table I on our data: sequences, methods, cached runs, report and figures.

May import: errors, config, voxels, io, metrics, stage1, stage2, pipeline, training, datasets, online
"""
