# The candidate of session 11 (issue 13; benchmarks/model/README.md, "Session 11"), NOT shipped: config/train.yaml
# with a fifth height band above 20 m, the path-strip hints (model.prior_reach) and sampling.rate_power 0.6 stored
# in the checkpoint, which gdm_benchmark then uses. It won on val/val2 and lost on the test sequences. Reproduce:
#   gdm_train --blocks data/blocks/2013_05_28_drive_0000_sync --config benchmarks/model/train_five_bands_strip.yaml \
#       --out five_bands_strip.pt --threads 1
#   gdm_benchmark --root data/kitti360_synth --blocks data/blocks --checkpoint five_bands_strip.pt --out OUT
sampling:
  rate_power: 0.6
corridor:
  width: 20.0
  width_min: 3.0
  width_max: 40.0
  sparse_width_rule: farthest   # Mode 3 training corridors as the benchmark runs them
  sparse_margin: 3.0
schedule:                  # the forward process; the checkpoint carries it, generation never overrides it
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
  # Karras et al.'s input/skip/output scaling per axis (gdm_ros/stage2/network.py), trained with its own loss weighting
  # (train.loss_weighting). data_std: along and left are the rms of the training groups' offsets; up is 3 m, half
  # its rms (6.1 m), chosen on the validation drives (IoU 2 m 30.2 % vs 29.4 % with 6 m and 28.4 % with 12 m).
  preconditioning: edm
  data_std: [0.33, 0.33, 3.0]
  # The cell prior (gdm_ros/stage2/cell_prior.py, issue 13): per cell a ground/structure kind (drawn once per cell), the
  # shares of the height bands below 0.5 m, 0.5-3 m, 3-10 m and above 10 m, and the point rate; every point is
  # denoised inside the band it drew. Chosen on val/val2 against the same run without the kind, both with
  # sampling.rate_power 0.5 (benchmarks/model/README.md, last section): Chamfer 1.579 vs 1.638 m, IoU 2 m 30.5 vs
  # 29.4 %, road share at the path 70.2 vs 61.6 % (ground truth 69.5 %), height W1 0.60 vs 0.56 m; the shipped
  # sampling.rate_power 0.75 was then chosen for this network.
  height_bands: [0.5, 3.0, 10.0, 20.0]
  structure_latent: true
  # Session 11 (issue 13): a fifth band above 20 m, and the prior also sees the sparse returns within 2 m of the path
  # 40 stations each way (gdm_ros/stage2/cell_prior.py path_strip_hints). Chosen on val/val2 against the network above (four
  # bands, no strip; benchmarks/model/README.md, "Session 11"): height W1 0.38 vs 0.48 m, Chamfer 1.571
  # vs 1.577 m, road share at the path 70.9 / 61.0 % vs 67.7 / 65.0 % (ground truth 84.0 / 54.9 %), IoU 6 m 43.8
  # vs 45.8 % (the cost), with sampling.rate_power 0.6 chosen for it.
  prior_reach: 40
train:
  iterations: 1000         # chosen on the validation maps: longer runs made worse maps (see RESULT below)
  ema_decay: 0.999         # the file's weights are the moving average (the trained ones are in its resume state)
  batch_blocks: 4          # crops of one block each, each at its own timestep
  crop_length: 40          # stations (m of path) per crop
  learning_rate: 0.002
  min_learning_rate: 0.0001
  grad_clip: 1.0
  # r of the paper is 5 (the default is 0, as here); measured here it ruins sampling: the batch-wide std(eps_hat) = 1 penalty makes the
  # network inflate its predictions where noise is not predictable (low t: MSE 1.2-1.3, worse than predicting 0),
  # and DDIM-10 maps of block 5 after 1000 iterations had 99 % of their points > 3 m above the road
  # (Chamfer 5.9 m vs 4.48 m for the centroids); with r = 0, 300 iterations already gave 3.99 m.
  reg_weight: 0.0
  # The noise MSE weighted by (r / data_std)^2, i.e. the MSE of the edm network output: with the plain noise MSE
  # the output is hardly trained at high noise, where it alone sets the x0 estimate the first DDIM steps follow
  # (benchmarks/model/README.md, last section).
  loss_weighting: preconditioned
  sparse_per_block: 50     # as the benchmark samples Mode 3 returns (50 per 150 m block)
  width_variants: 4
  mode1_fraction: 0.2
  max_seconds: 5000.0      # guard for the shared 2-core machine
  seed: 0
  log_every: 100
  checkpoint_every: 250
# RESULT with five bands and the path strip (issue 13, session 11): 1000 iterations in 518 s (1 thread), final loss
# -3.44, noise MSE 0.181. Mode 3, DDIM-10, mean of val/val2 against the session-5 network (tune_sampler.py, both at
# sampling.rate_power 0.6): Chamfer 1.571 vs 1.568 m, IoU 2 m 30.1 vs 30.7 %, IoU 6 m 43.8 vs 45.9 %, height W1
# 0.38 vs 0.46 m; at its own 0.75 the session-5 network gave Chamfer 1.577 m, W1 0.48 m.
# On the test sequences (make benchmark with it, Mode 3, I / II / III; shipped network in brackets): height W1
# 0.65 / 1.06 / 0.57 m (0.59 / 0.88 / 0.46), share >= 3 m 35.8 / 34.4 / 32.9 % (39.7 / 39.1 / 38.2; ground truth
# 40.4 / 40.4 / 39.7), road share at the path 72.0 / 76.1 / 69.5 % (68.2 / 70.4 / 62.4; ground truth 64.4 / 68.8 /
# 79.8), Chamfer 1.69 / 1.53 / 1.35 m (1.69 / 1.54 / 1.35). Earlier RESULTs: config/train.yaml.
