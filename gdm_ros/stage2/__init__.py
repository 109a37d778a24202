"""Stage 2 of the method (paper Sec. III-D): group diffusion around the stage-1 centroids.

The noise schedule and its samplers (:mod:`.schedulers`, diffusers' ``set_timesteps`` / ``step`` / ``add_noise``),
the network eps_theta (:mod:`.network`), the contract between a sampler and a trained network (:mod:`.denoiser`),
the cell prior that says how much of each height band a cell holds (:mod:`.cell_prior`), what each group is told
of the sparse returns around it (:mod:`.conditioning`), sampling a tile's groups
(:mod:`.denoising`) and the training loss (:mod:`.losses`).

May import: errors, config, voxels, stage1
"""
