# Stage 2 of the shipped checkpoint gdm_ros/resources/gdm_default.pt (make train): the stage-1 run of
# config/train.yaml continued to 6000 iterations; everything else must stay equal to train.yaml, or --resume
# refuses the file. The cosine learning-rate schedule is computed for the new total, so it resumes at its midpoint.
#   gdm_train --blocks data/blocks/2013_05_28_drive_0000_sync --config config/train_continue.yaml \
#       --out gdm_ros/resources/gdm_default.pt --resume --threads 1
# Results of both stages: config/train.yaml.
corridor:
  width: 20.0
  width_min: 3.0
  width_max: 40.0
  sparse_width_rule: farthest   # Mode 3 training corridors as the benchmark runs them
  sparse_margin: 3.0
diffusion:
  num_train_timesteps: 1000
  beta_schedule: linear
  beta_start: 0.0001
  beta_end: 0.02
model:
  # candidate C of benchmarks/model/README.md: per-point MLP width 32, grid conv 48 channels x 8 dilated blocks
  hidden: 32
  grid_channels: 48
  grid_layers: 8
  time_embed: 32
  pooling: mean_square     # count-invariant (benchmarks/model/README.md: max-pooling learned the point count)
train:
  iterations: 6000
  batch_blocks: 4          # crops of one block each, each at its own timestep
  crop_length: 40          # stations (m of path) per crop
  learning_rate: 0.002
  min_learning_rate: 0.0001
  grad_clip: 1.0
  # r of the paper is 5; measured here it ruins sampling: the batch-wide std(eps_hat) = 1 penalty makes the
  # network inflate its predictions where noise is not predictable (low t: MSE 1.2-1.3, worse than predicting 0),
  # and DDIM-10 maps of block 5 after 1000 iterations had 99 % of their points > 3 m above the road
  # (Chamfer 5.9 m vs 4.48 m for the centroids); with r = 0, 300 iterations already gave 3.99 m.
  reg_weight: 0.0
  sparse_per_block: 50     # as the benchmark samples Mode 3 returns (50 per 150 m block)
  width_variants: 4
  mode1_fraction: 0.2
  max_seconds: 3000.0      # guard for the shared 2-core machine (counts both stages)
  seed: 0
  log_every: 100
  checkpoint_every: 250
