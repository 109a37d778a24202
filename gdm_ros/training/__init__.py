"""Training the stage-2 network on ground-truth block maps, and the one checkpoint reader and writer.

May import: errors, config, voxels, provenance, stage1, stage2
"""
