# Training configuration of the shipped checkpoint gdm_ros/resources/gdm_default.pt (make train): the five drives of
# the training split (SPLITS['train'] of gdm_ros/datasets/synth/world.py: the classic street 00 and the styled drives
# train1-4, 15.3 km, one sensor profile), every setting chosen on the validation split (held-out styles and the
# os1_64 profile; benchmarks/model/validate.py), never on a test drive:
#   gdm_train --blocks data/blocks/2013_05_28_drive_00{00,06,07,08,09}_sync --config config/train.yaml \
#       --out gdm_ros/resources/gdm_default.pt --threads 1
# The defaults of gdm_ros/config.py are this recipe (test/test_config.py holds this file, GdmConfig() and the config
# the checkpoint stores equal); the keys are listed here for their reasons.
# The corridor section is stage 1 as run on every training block to make its groups (Mode 3 from sparse
# returns sampled from the block, plus Mode 1 for a share of the crops); ground_offset comes from each block.
# One torch thread: the run is then bitwise reproducible (two threads were not faster for this small network).
# RESULT: see the end of this file.
corridor:
  width: 20.0
  width_min: 3.0
  width_max: 40.0
  sparse_width_rule: farthest   # Mode 3 training corridors as the benchmark runs them
  sparse_margin: 8.0        # chosen on the validation split (see 'corridor.sparse_margin 8 m' below)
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
  height_bands: [0.5, 3.0, 10.0]
  structure_latent: true
  # Every group is told of the sparse returns on its side within 20 m ahead and behind (gdm_ros/stage2/conditioning.py:
  # how far outward of the innermost return of each band it stands, the outermost road return, the tallest return,
  # their number, and the density of structure and road returns at its own distance from the path). One network
  # serves every mode: without returns the field is zero, as on the Mode 1 crops it is trained on.
  return_reach: 20
train:
  iterations: 4000         # over 15.3 km of five drives; see RESULT below and 'train.iterations 4000'
  ema_decay: 0.999         # the file's weights are the moving average (the trained ones are in its resume state)
  batch_blocks: 4          # crops of one block each, each at its own timestep
  crop_length: 40          # stations (m of path) per crop
  learning_rate: 0.002
  min_learning_rate: 0.0001
  grad_clip: 1.0
  # No mean/std regulariser (r of the paper, 5 there; gdm_ros/stage2/losses.py): measured here it ruins sampling: the
  # batch-wide std(eps_hat) = 1 penalty makes the network inflate its predictions where noise is not predictable
  # (low t: MSE 1.2-1.3, worse than predicting 0), and DDIM-10 maps of block 5 after 1000 iterations had 99 % of
  # their points > 3 m above the road (Chamfer 5.9 m vs 4.48 m for the centroids); with r = 0, 300 iterations
  # already gave 3.99 m.
  # The noise MSE weighted by (r / data_std)^2, i.e. the MSE of the edm network output: with the plain noise MSE
  # the output is hardly trained at high noise, where it alone sets the x0 estimate the first DDIM steps follow
  # (benchmarks/model/README.md, last section).
  loss_weighting: preconditioned
  sparse_per_block: 50     # as the benchmark samples Mode 3 returns (50 per 150 m block)
  sparse_count_max: 4.0    # each draw takes 1 .. 200 returns: fewer or more than at inference degrade or help gracefully
  width_variants: 4
  # Half the draws from the map of the block's own scans (as kitti360_to_bag draws a bag's returns; gdm_train
  # --scans data/kitti360_synth), 4000 iterations in 1185 s, one thread, at 62c46cf: on the validation split
  # (validate.py --every 2, three draws) worse with the ground-truth map's returns (Mode 3 CD 1.73 vs 1.67 m, IoU6
  # 45.6 vs 46.6 %, height W1 1.00 vs 0.88 m, towers 0.78 vs 0.62 %) and with the converter's (--sparse-from scans:
  # CD 1.75 vs 1.68 m, IoU6 45.2 vs 46.4 %, towers 0.84 vs 0.59 %; height W1 0.99 vs 1.09 m the one gain). On the
  # kitti360 profile it raised the share above 3 m to 28.0 % (21.4; ground truth 29.5) in the wrong places: CD 1.85
  # vs 1.72 m. The network cannot tell a scan's draw from the map's by what it is given, so it hedges; a field of
  # where the beams could see would let it. Not shipped: 0.
  scan_draw_fraction: 0.0
  mode1_fraction: 0.2
  max_seconds: 5000.0      # guard for the shared 2-core machine
  seed: 0
  log_every: 100
  checkpoint_every: 250
# Every validation figure below but those of the sampling pseudocounts was measured with the prior's estimate alone
# (validate.py --variant sampling.band_pseudocount=0,sampling.ground_pseudocount=0,sampling.rate_pseudocount=0 gives
# that sampler); those of band_pseudocount with ground_pseudocount and rate_pseudocount 0.
# Every validation figure below was scored as before 2026-12-24: each block imagined and scored on its own stations,
# so the fifth of its ground truth that lies past its ends counted as missed (README, "Benchmark"). Scored as now
# (validate.py, the block imagined along its drive 40 m past its ends, scored within 40 m of its own path), the
# shipped model: Mode 1 CD 2.67 m, IoU 6/2 36.0 / 23.4 %; Mode 3 CD 1.86 m, IoU 6/2 43.2 / 28.8 %, road at path 63.6
# (55.2), > 3 m 39.1 (46.5), height W1 1.42, lateral W1 3.05, towers 1.27 (0.76), isolated 0.01 (0.08); Mode 3/1 0.70.
# corridor.sparse_margin 8 m (was 3; chosen on the validation split scored as now, every 2nd block, Mode 3 over draws
# 0 1 2; validate.py --every 2 --checkpoint ...): this recipe retrained with it against the 3 m one, ground truth in
# brackets:
#                 CD [m]  IoU 6/2 [%]   road at path  > 3 m        height W1  lateral W1  towers       Mode 3/1
#   Mode 3, 8 m   1.79    43.5 / 28.6   63.9 (55.5)   38.5 (45.3)  1.39       2.93        1.09 (0.71)  0.655
#   Mode 3, 3 m   1.89    42.5 / 28.6   64.4          38.6         1.40       3.17        1.18         0.693
#   Mode 1, 8 m   2.73    35.6 / 23.1   62.8          44.2         1.68       5.33        1.86
#   Mode 1, 3 m   2.73    35.3 / 23.1   64.0          44.2         1.69       5.43        2.05
# The farthest of the few returns near a station is a low estimate of how far the street reaches; with the margin
# the map reaches on, and the network (trained on such corridors) leaves the outer cells empty where they are.
# Tried on the 3 m model at generation only and not kept: sparse_margin 8 (CD 1.78 m, but > 3 m 37.6 % and a road
# share of 65.4 %), sparse_window 30 (CD 1.81 m, lateral W1 2.40 m, > 3 m 37.8 %), sampling.rate_power 1.25 (CD
# 1.94 m, > 3 m 42.3 %, road share 61.0 %, towers 1.35 %).
# Tried on the shipped (8 m) model at generation only and not kept: sparse_window 30 (validate.py --every 2 --variant
# corridor.sparse_window=30): CD 1.76 against 1.79 m, lateral W1 2.36 against 2.93, towers 0.92 against 1.09 %, but
# IoU 6/2 43.2 / 28.2 against 43.5 / 28.6 %, > 3 m 37.3 against 38.5 % (ground truth 45.3) and road at path 65.6
# against 63.9 % (55.5): it trades the heights and the road for the layout.
# sampling.rate_power 1.25 on it (same split): the heights come closer (> 3 m 42.4 %, height W1 1.34, road at path
# 60.4 %) for CD 1.83 m, IoU 6/2 43.2 / 28.3 % and towers 1.25 %: not kept either; the heights need the model, not
# the rate.
# sampling.band_pseudocount 1 (gdm_ros/stage2/cell_prior.py CellEstimate.observed; run time, the checkpoint unchanged):
# the sparse returns near a structure cell share its points among the structure bands as a Dirichlet update of the
# prior's shares (the prior counts as this many returns). On the validation split (validate.py --every 2 --variant
# sampling.band_pseudocount=N, Mode 3 over draws 0 1 2; 0 is the prior alone, ground truth in brackets):
#                 CD [m]  IoU 6/2 [%]   road at path  > 3 m        height W1  lateral W1  towers
#   0 (prior)     1.79    43.5 / 28.6   63.9 (55.5)   38.5 (45.3)  1.39       2.93        1.09 (0.71)
#   10            1.78    43.7 / 28.7   63.8          38.7         1.38       2.93        1.05
#   3             1.78    43.8 / 28.8   63.7          39.0         1.36       2.93        1.01
#   1             1.77    44.0 / 29.0   63.5          39.4         1.34       2.93        1.00
#   0.3           1.78    44.2 / 29.0   63.3          39.8         1.34       2.93        1.04
# 1 is better than the prior alone in every figure and in each held-out style and profile (CD hillside 1.80 -> 1.77,
# parkside 1.66 -> 1.63, wide_setback 1.85 -> 1.84, kitti360 1.86 -> 1.84, os1_64 1.75 -> 1.74 m); 0.3 moves the
# heights further for more towers and CD. Mode 1 has no returns and is unchanged.
# sampling.rate_pseudocount 1 and ground_pseudocount 3 (CellEstimate.observed_rates / observed_ground; run time):
# the returns' density at a cell's distance also corrects its point count (a Gamma-Poisson update, the prior worth
# rate_pseudocount returns) and their share on the ground its kind (the prior's expected ground share worth
# ground_pseudocount returns; P(structure) then meets the posterior). The prior gave a cell beside the path the
# training streets' count and kind (drive 0011, prior_calibration.py: 5.0-6.0 points per cell within 3 m of the
# path, ground truth 3.3-5.1; P(structure) 0.31-0.42 against 0.18-0.36). Same split and draws, band_pseudocount 1:
#                 CD [m]  IoU 6/2 [%]   road at path  > 3 m        height W1  lateral W1  towers
#   neither       1.77    44.0 / 29.0   63.5 (55.5)   39.4 (45.3)  1.34       2.93        1.00 (0.71)
#   g1            1.77    44.8 / 29.8   61.2          44.3         1.16       2.16        0.92
#   r1            1.75    44.3 / 29.4   62.4          40.3         1.29       2.72        0.95
#   g0.3 r1       1.79    45.8 / 30.3   58.8          47.9         1.16       1.82        0.84
#   g1 r1         1.76    45.4 / 30.3   60.4          45.5         1.14       1.92        0.84
#   g1 r3         1.76    45.0 / 30.0   60.8          44.9         1.15       2.03        0.88
#   g3 r1         1.73    44.9 / 30.1   61.5          43.1         1.17       2.26        0.89
#   g3 r3         1.74    44.7 / 29.8   62.0          42.6         1.19       2.42        0.92
#   g10 r1        1.73    44.5 / 29.7   62.0          41.4         1.23       2.58        0.94
# g3 r1 is better than neither in every figure and lowers CD in each held-out style and profile (hillside 1.77 ->
# 1.76, parkside 1.63 -> 1.57, wide_setback 1.84 -> 1.80, kitti360 1.84 -> 1.80, os1_64 1.74 -> 1.70 m; g1 r1 loses
# CD on hillside); it moves kitti360's share above 3 m away from its ground truth (34.8 -> 36.9 %, 29.5) and its
# height W1 1.17 -> 1.20 m. With 4x the returns (--sparse-per-block 200) g3 r1 gives CD 1.42 m, IoU 6/2 50.4 / 34.0 %,
# height W1 1.00 m, lateral W1 1.30 m: more returns help.
# sampling.ground_margin 0.5 (gdm_ros/stage2/conditioning.py ground_levels; run time): 5-13 % of the held-out styles'
# points stand more than 0.5 m below the road (hillsides and setbacks, most of them 10 m and more from the path),
# none of the map's (clip_vertical's floor, -0.25 m). Where the ground returns at a cell's distance stand on average
# less than the margin over the floor, its ground points stay within the margin of their level, the floor lowered
# to allow it. Same split and draws, on top of g3 r1 (> 3 m and lateral W1 move by 0.01-0.05 at most):
#                 CD [m]  IoU 6/2 [%]   road at path  height W1  below -0.5 m (hillside / parkside / wide_setback)
#   0 (off)       1.73    44.9 / 30.1   61.5 (55.5)   1.17       0 / 0 / 0 % (ground truth 13 / 5 / 7)
#   0.25          1.69    45.5 / 30.4   56.7          1.04
#   0.5           1.69    45.4 / 30.4   55.6          1.04       5 / 2 / 3 %
#   1.0           1.69    45.2 / 30.3   54.6          1.05
#   floor -3 m    1.75    43.9 / 29.2   45.3          1.17       (clip_vertical -3:40, no margin: the network sends
#                                                                ground points under the road everywhere)
# 0.5 lowers CD and height W1 in each held-out style and profile (CD hillside 1.76 -> 1.68, parkside 1.57 -> 1.56,
# wide_setback 1.80 -> 1.76, kitti360 1.80 -> 1.74, os1_64 1.70 -> 1.66 m). Mode 1 has no returns and is unchanged.
# sampling.kind_reach 40 (run time): the kind and structure shares of a cell hear the returns within 40 stations
# instead of the field's 20. Why: on every 4th validation block (draw 0), the share of the map's points within 1 m of
# the path standing 3 m or more up hardly followed the street's (ground truth 0-61 % per block, the map 14-45 %, a
# mean error of 14 points): a cell there heard 0.2-0.6 returns in 20 stations. Same split and draws, on top of
# ground_margin 0.5 (the counts' reach is the field's 20 unless said):
#                 CD [m]  IoU 6/2 [%]   road at path  > 3 m        height W1  lateral W1  towers
#   20            1.69    45.4 / 30.4   55.6 (55.5)   43.1 (45.3)  1.04       2.27        0.90 (0.71)
#   40            1.68    45.7 / 30.7   55.1          43.8         1.01       2.22        0.83
#   40, counts 40 1.68    45.8 / 30.9   55.4          43.7         1.02       2.31        0.82
#   60, counts 60 1.69    46.1 / 31.1   55.4          44.1         1.02       2.36        0.78
# 40 lowers CD, height W1 and towers in each held-out style and profile; lateral W1 falls on wide_setback (3.28 ->
# 3.13) and kitti360 (3.16 -> 3.01) and rises on hillside (1.57 -> 1.62), parkside (1.28 -> 1.31) and os1_64 (1.82 ->
# 1.83 m). The counts keep the field's reach: heard over 40 or 60 stations they cost lateral W1 (where the structure
# stands changes within a block, what kind of street it is holds longer).
# Tried and not kept (not in the code): the floor lowered only where the level itself lies under clip_vertical's
# floor (a cell whose ground returns stand at the road's own level keeps -0.25 m). Same split and draws, on top of
# kind_reach 40: CD 1.68 m as before, IoU 6/2 45.8 / 30.8 (45.7 / 30.7) %, road at path 56.3 against 55.2 (ground truth
# 55.5): closer to its ground truth on wide_setback (64.9 against 63.4, 71.7) and kitti360 (63.2 against 61.4, 75.1),
# farther on hillside (46.9 / 46.3, 38.3), parkside (53.2 / 52.0, 49.0) and os1_64 (52.8 / 52.0, 45.7): no better.
# Also tried on top of kind_reach 40 and not kept: ground_pseudocount 6 with band_pseudocount 2 (the prior's weight
# against twice the returns as it was against the 20 stations' returns): CD 1.68 m, IoU 6/2 45.2 / 30.3 %, > 3 m 42.1 %,
# height W1 1.06 m, lateral W1 2.45 m, worse in all but CD: the reach helps by the evidence it adds. band_pseudocount
# 0.5: CD 1.68 m, IoU 6/2 45.9 / 30.9 %, > 3 m 44.1 %, but road at path 54.9 %, height W1 1.02 m, towers 0.84 %: within
# a few hundredths of 1 in every figure, some better, some worse.
# Tried and not kept (not in the code): the kind and structure shares from one Gamma-Poisson update per band (each
# band's expected count a prior worth one return, its returns at the cell's distance a Poisson count at one scale per
# corridor, so that a band the returns should have hit and did not loses its share) in place of ground_pseudocount's
# and band_pseudocount's updates. Same split and draws, on top of kind_reach 40: CD 1.70 m, IoU 6/2 44.9 / 30.1 %,
# road at path 54.2 %, > 3 m 42.9 %, height W1 1.05 m, lateral W1 2.41 m: worse in all but towers (0.83 %).
# The road under every station (gdm_ros/stage1/grouping.py station_road_heights): the returns' heights were measured
# from a road taken from the cells' anchors and interpolated where a station held none, so in the 42 m margin of a
# Mode 3 chunk (cells only inside it) the road was held flat at the end cells' height, up to 1.8 m off on the grades
# of validation drive 0013. It is now the path's height less ground_offset at every station. Training prepares its
# fields with it too (0.8 % of the training groups' features change), so the recipe was trained again (make train:
# 729 s with a validation on the other core; run again for the shipped file with the margin below, 645 s with a
# distillation there, the same weights bit for bit, final loss -3.25, noise MSE 0.148). Every 2nd validation block,
# Mode 3 over draws 0 1 2 (ground truth in brackets):
#                          CD [m]  IoU 6/2 [%]    road at path  > 3 m   height W1  lateral W1  towers  Mode 1 CD, IoU 6/2
#   before (1769ab538128)  1.68    45.68 / 30.72  55.15 (55.52) 43.78   1.01       2.22        0.83    2.73, 35.64 / 23.14
#   the fix, same weights  1.68    45.67 / 30.74  55.41         43.76   1.02       2.22        0.81
#   the fix, retrained     1.68    45.64 / 30.74  55.35         43.75   1.02       2.21        0.80    2.74, 35.49 / 23.09
# sampling.ground_margin 0.25 on both sides of every level (run time): with the floor 0.5 m under a road level of 0 the
# network spread the road's ground points down to it (drive 0013's first 600 m: 4.9 % of the map's points within 3 m
# of the path more than 0.5 m under a flat road, none of the ground truth's). A ground-band point of a cell with a
# level now stays within the margin of it on both sides. On the retrained checkpoint, same split and draws:
#   margin 0.5, floor only     1.68    45.64 / 30.74  55.35         43.75   1.02       2.21        0.80
#   0.25 about the level       1.68    45.74 / 30.81  56.50         43.75   1.01       2.21        0.80
# The same or better in every style (CD parkside and kitti360 -0.01 m, IoU 6 m +0.0-0.2); the road share at the path
# nearer its ground truth on wide_setback (65.2 against 63.6, 71.7) and kitti360 (63.2 / 61.5, 75.1), farther on
# hillside (46.8 / 46.1, 38.3), parkside (53.6 / 52.7, 49.0) and os1_64 (53.2 / 52.3, 45.7): 7.8 points from it on
# average against 8.0.
# sampling.ground_spread 10 (conditioning.ground_levels; run time): 50 returns per 150 m leave most cells without a
# ground return within 2 m of their distance from the path, so those kept the floor of clip_vertical (-0.25 m) while
# the ground beside them fell away. A cell farther than 3 m from the path with no level of its own now takes the mean
# of the ground returns weighted by a Gaussian of this many metres in the difference of distances. Same split and
# draws, the shipped checkpoint (ground truth in brackets):
#                 CD [m]  IoU 6/2 [%]    road at path   > 3 m   height W1  lateral W1  towers
#   0 (none)      1.68    45.74 / 30.81  56.50 (55.52)  43.75   1.01       2.21        0.80
#   10            1.67    46.03 / 30.96  56.49          43.73   0.95       2.23        0.80
#   20            1.67    46.04 / 30.92  56.49          43.73   0.94       2.23        0.80
# (20 with the fallback's grid at 0.25 m; 10 and the shipped code sum it on a grid of a sixth of the spread.) Points
# more than 0.5 m under the road, 0 -> 10: hillside 5 -> 7 % (ground truth 13), wide_setback 3 -> 5 (7), kitti360 3 ->
# 5 (8), os1_64 3 -> 5 (8), parkside 2 -> 2 (5). 10 lowers CD (by 0.00-0.02 m) and height W1 (by 0.02-0.08 m) and
# raises IoU 6 m (by 0.1-0.4) in each held-out style and profile; lateral W1 rises by 0.00-0.03 m in each, the one
# figure that moves the other way. A first cut on every 4th block (draws 0 1): CD 1.71 / 1.70 / 1.70 / 1.70 m and
# height W1 0.98 / 0.95 / 0.94 / 0.94 m for 0 / 5 / 10 / 20. Kept out of the 3 m nearest the path (tried at 1.5 m:
# road share at the path 56.41 against 56.69 there, the rest the same).
# Tried and not kept (not in the code): sampling.clear_lane, the cells within vehicle.half_width of the path given
# no share above 3 m unless a return stands over the lane (more than vehicle.height up) within 20 stations. Same
# split and draws, on top of g3 r1: CD 1.72 m (lower in each style), IoU 6/2 45.0 / 30.3 %, but road at path 72.2 %
# against 61.5 (ground truth 55.5) and > 3 m 41.9 against 43.1 %: the validation streets' crowns over the road are
# seldom hit by 50 returns per 150 m, so the rule clears true structure too.
# Tried and not kept (not in the code): model.return_columns (the field also giving each cell the mean height of the structure returns
# at its distance and the tallest within 3 m), this recipe retrained with it (make train, 1165 s on this day's
# machine): Mode 3 CD 1.80 m, IoU 6/2 42.7 / 28.4 %, > 3 m 38.9 %, height W1 1.38 m, towers 1.15 %; Mode 1 CD 2.70 m.
# The network did not use the heights it was told: its band shares stayed the training streets'
# (benchmarks/model/prior_calibration.py on drive 0011, 2 m and more from the path: 3-10 m 0.24-0.37 of a cell's
# points predicted, 0.41-0.54 true).
# Where the heights go wrong (every 2nd validation block, Mode 3, draw 0, the shipped model; share of all points per
# height band above the road, ground truth in brackets): 1-2 m 11.5 (5.9) against 0.5-1 m 1.9 (3.9) and 2-2.9 m 3.7
# (4.6); 4-6 m 20.7 (13.8) against 3.1-4 m 3.1 (5.8) and 7-9.9 m 3.9 (10.4); 9.9-10.1 m 2.1 (0.4). Within each band
# the points gather about its middle (and pile on the edge at 10 m, where the clip holds those the network would
# send across). DDPM-1000 does the same (every 8th block, Mode 1: 4-6 m 16.0 against 13.6 true, 7-9.9 m 5.3
# against 10.1), and the training streets have no such peak (3.1-4 / 4-5 / 5-6 / 7-8 m: 5.5 / 5.6 / 4.6 / 2.8 %): it
# is the network's, not the sampler's or the data's. Tried and not kept (not in the code): finer bands, this recipe
# retrained with model.height_bands [0.5, 1.5, 3, 6, 10] (586 s) and [0.5, 1.5, 3, 4.5, 6, 8, 10, 14] (579 s); each
# band then gathers about its own middle, at a smaller scale. Same split and draws 0 1 2:
#                 CD [m]  IoU 6/2 [%]    road at path   > 3 m   height W1  lateral W1  towers  Mode 1 CD, IoU 6/2
#   shipped (4)   1.67    46.04 / 30.96  56.49 (55.52)  43.73   0.95       2.23        0.80    2.74, 35.49 / 23.09
#   6 bands       1.67    45.92 / 30.86  56.40          43.23   0.91       2.16        0.78    2.68, 35.44 / 23.76
#   9 bands       1.68    44.20 / 30.37  57.28          43.40   0.89       2.16        0.78    2.84, 33.47 / 22.24
# 6 bands lowers height W1 in each held-out style and profile (by 0.02-0.04 m) at the same CD, but costs IoU 6 m on
# hillside (-0.5), parkside and os1_64 (-0.2), and the share above 3 m moves away from its ground truth (Mode 1 too:
# 42.96 against 44.24, 45.29 true): a trade, not a gain. The spread inside a band is what the network has to learn.
# train.iterations 4000, shipped: the same recipe trained twice and three times as long (the
# cosine decay over the whole run; gdm_train with this file and iterations 4000 / 6000, one thread: 1247 s / 1785 s
# with the two runs sharing the cores, final loss -3.60 / -3.56), every 2nd validation block, draws 0 1 2 (ground
# truth in brackets):
#                 CD [m]  IoU 6/2 [%]    road at path   > 3 m   height W1  lateral W1  towers       Mode 1 CD, IoU 6/2
#   2000          1.67    46.04 / 30.96  56.49 (55.52)  43.73   0.95       2.23        0.80 (0.71)  2.74, 35.49 / 23.09
#   4000          1.67    46.59 / 31.32  59.42          43.92   0.88       2.19        0.62         2.72, 36.42 / 23.80
#   6000          1.68    46.74 / 31.21  59.95          44.06   0.88       2.21        0.65         2.72, 36.90 / 24.09
# 4000 is as good or better in CD, IoU 6 and 2 m and height W1 in each held-out style and profile (IoU 6 m +0.3 to
# +1.0, height W1 -0.02 to -0.09 m), in lateral W1 in four of five (parkside +0.01 m), towers nearer or under their
# ground truth in each. The road share at the path rises by 2-4 points in every style: nearer its ground truth on
# wide_setback (68.7 against 65.2, 71.7) and kitti360 (66.5 / 63.1, 75.1), farther on hillside (49.1 / 46.8, 38.3),
# parkside (56.3 / 53.6, 49.0) and os1_64 (55.9 / 53.2, 45.7): 8.0 points from it on average against 7.8. In Mode 1
# lateral W1 is 0.13 m worse (5.45 against 5.32) and the road share 3.8 points higher (66.61 against 62.81). Longer
# training spreads each band a little (4-6 m 18.0 % of the points against 20.7, true 13.8; 7-9.9 m 5.4 against 3.9,
# true 10.4) and takes the hump at 0.25-0.5 m off the road (3.3 % against 5.6, true 3.3). 6000 buys no more.
# (The recipe of 2026-12-16 got worse past 1000 iterations, RESULT below: it had no return field and one drive.)
# make train's command on this file gives the shipped weights bit for bit (1279 s on one thread, the other core
# busy); make distill on them 3072 s. Every RESULT below is of the 2000-iteration recipe it replaced.
# RESULT (issue 26): 2000 iterations over the training split in 350 s (1 thread, the other core busy), final loss
# -3.83, noise MSE 0.149. On the whole validation split (71 blocks, 10.7 km, Mode 3 over sparse draws 0 1 2; means over
# blocks; benchmarks/model/validate.py), against the checkpoint it replaces (1000 iterations on drive 0000 alone, no
# return field, sampling.rate_power 0.75, no outlier filter); ground truth in brackets:
#                 CD [m]  IoU 6/2 [%]   road at path  > 3 m    height W1  lateral W1  towers   isolated  Mode 3/1
#   Mode 3 new    3.24    37.8 / 26.3   64.7 (54.9)   38.6 (46.5)  1.43   3.97        1.10 (0.58)  0.00 (0.08)  0.80
#   Mode 3 old    3.41    34.6 / 23.6   70.5          38.9         1.72   4.76        1.71         1.53         0.86
#   Mode 1 new    4.05    31.0 / 21.5   64.1          44.2         1.71   6.82        2.07         0.00
#   Mode 1 old    3.97    30.5 / 21.8   69.1          42.2         1.68   6.69        1.33         1.01
# How it was chosen (every 2nd validation block, 3 draws): the shipped recipe trained on the whole split instead of
# drive 0000 was no better (Mode 3 CD 3.49 vs 3.44 m, lateral W1 5.16 vs 4.96 m); the return field with the innermost /
# outermost returns, heights and counts (no densities) gave 3.34 m / 4.09 m after 1000 of 3000 iterations; adding the
# two densities 3.26 m / 3.88 m at 1000 and 3.22 m / 4.26 m at 2000 iterations; sampling.rate_power 1.0 then moved the
# share above 3 m from 33.5 to 38.1 % (ground truth 45 %) and height W1 from 1.60 to 1.40 m for +0.04 m of CD, and was
# kept. sampling.isolated_radius 2 m alone, on the old checkpoint: isolated 1.53 -> 0.01 %, IoU 6 m 33.9 -> 36.0 %,
# CD 3.44 -> 3.42 m. Mode 1 is about as before in CD (+0.08 m) with more towers: the field is zero there.
# That recipe, run again (make train TRAIN_OUT=out/retrain.pt, 331 s of training, 358 s with the data preparation),
# gave its checkpoint bit for bit. With sparse_margin 8, `make train` (368 s) gave the candidate run's weights bit for
# bit (out/cand_m8.pt, 440 s with the other core busier).
# Fewer and more returns (every 2nd validation block; validate.py --every 2 --sparse-per-block N, Mode 3, draws 0 1 2
# for 50 and 200, draw 0 for none):
#                 CD [m]  IoU 6/2 [%]   road at path  > 3 m   height W1  lateral W1  towers
#   no returns    4.09    30.2 / 21.1   64.0          44.1    1.70       6.99        2.08   (Mode 1: 4.09, 30.2 / 21.1)
#   50 per block  3.26    37.2 / 26.3   64.9          38.1    1.39       4.10        1.01
#   200 per block 2.85    42.6 / 30.1   68.6          33.1    1.49       2.46        0.70
# Four times the returns is better in accuracy and layout, worse in the height profile (fewer points above 3 m).
# Sampler settings tried on this model and not kept (validate.py --every 2 --variant ..., Mode 3): rate_power 1.25 /
# 1.5 put 41.9 / 45.2 % above 3 m (1.0: 38.1 %, ground truth 45 %) for CD 3.30 / 3.34 m (1.0: 3.26 m) and a road
# share at the path of 61.4 / 58.3 %; clip_vertical -2 or -6 m (for the hillside's ground below the road) took the road
# share at the path to 48 % (ground truth 54.5 %) for CD 3.28 m. Each trades one figure for another.
# Earlier recipes (drive 0000 only, no return field):
# RESULT with the cell prior (issue 13, session 5): 1000 iterations in 1450 s (1 thread, machine shared with four
# other engineers), final loss -3.48 (diffusion + prior; the Poisson term leaves out log n!, hence negative), noise
# MSE 0.186. Mode 3, DDIM-10, sampling.rate_power 0.75, mean of val/val2 (tune_sampler.py --checkpoint OLD
# --checkpoint NEW): Chamfer 1.590 vs 1.766 m, IoU 2 m 30.4 vs 29.9 %, share >= 3 m above the road 43.1 % (ground
# truth 41.8 %, before 23.7 %), height W1 0.50 vs 1.88 m; IoU 6 m 45.6 vs 46.8 %.
# RESULT before the cell prior (torch 2.13 CPU, 1 thread; the taller synthetic streets of issue 13): 1000
# iterations over the 29 blocks of drive 0000 in 700 s on a machine shared with other jobs (249 s on an idle one
# for the earlier data), final loss (weighted) 1.076, noise MSE 0.233; 3.4 MB file (EMA weights + resume state:
# optimiser and the trained weights). On the validation drives (Mode 3, DDIM-10, driven volume kept free;
# benchmarks/model/tune_sampler.py --checkpoint OLD --checkpoint NEW) it beat the network trained on the earlier
# streets in Chamfer distance: val 1.82 vs 1.88 m, val2 1.77 vs 1.81 m (IoU 2 m 27.8 vs 28.3 % and 29.5 vs 30.2 %).
# Why 1000 iterations: on the validation drives val and val2 (Mode 3, DDIM-10, benchmarks/model/README.md) the maps
# of a 6000-iteration run got worse with every 1000 iterations (IoU 2 m 30.3 -> 26.8 %, Chamfer 1.68 -> 1.88 m)
# while the loss stayed flat, and on blocks of this training drive too (not overfitting); full runs of 1000 and
# 2000 iterations gave IoU 2 m 29.4 and 28.9 % (with data_std up 6 m). Benchmark: benchmarks/RESULTS.md.
distill:                    # the few-step students beside the checkpoint (make distill; gdm_ros/training/distillation.py)
  teacher_steps: 16         # rounds 16 -> 8 -> 4 -> 2 -> 1 DDIM steps, each student teaching the next
  fewest_steps: 1
  iterations: 800           # per round, over the training split's blocks
  batch_blocks: 8           # crops per step, all at one of the student's timesteps
  learning_rate: 0.0001
  min_learning_rate: 1.0e-05
  grad_clip: 1.0
  seed: 0
# Remade for the checkpoint trained again after the road fix (make distill TRAIN_OUT=out/fix.pt, 2980 s on one thread
# with the other core training and validating). That run read its teacher from a file with the shipped weights bit
# for bit and sampling.ground_margin 0.5 (the file made before the margin's default became 0.25; distillation never
# reads the margin: its clips are the bands' alone); the shipped file, the same weights with the margin 0.25, was put
# in its place before the students were written, so they carry its sha256.
# Remade for the checkpoint with sparse_margin 8 (make distill, 2483 s with a benchmark sharing the cores). The
# figures below are of the students of the 3 m checkpoint, scored the old way (see above); the new students against
# DDPM-1000 are in benchmarks/RESULTS.md (Mode 3 CD +1.7-2.0 %, Mode 1 +2.4-2.6 % at two steps).
# RESULT (issue 28): the four rounds in 1595 s on one CPU thread (the other core busy) plus the data preparation;
# students for 8, 4, 2 and 1 steps (gdm_ros/resources/gdm_default.students.pt). make distill run again: the same
# four students bit for bit (1558 s in all). On every 4th validation
# block (19 blocks, 2.8 km; Mode 3 over sparse draws 0 1; benchmarks/model/validate.py --every 4 --seeds 0 1
# --variant sampling.sampler=S,sampling.steps=N), CD [m] Mode 1 / Mode 3 and towers [%] Mode 1 / Mode 3 (ground
# truth 0.55):
#                 DDIM 10       DDIM 4        DDIM 2        DDIM 1        student 4     student 2     student 1
#   CD            4.03 / 3.30   4.09 / 3.34   4.15 / 3.40   4.28 / 3.50   4.07 / 3.33   4.10 / 3.35   4.12 / 3.37
#   towers        2.08 / 1.05   2.52 / 1.26   2.85 / 1.43   4.12 / 2.22   2.46 / 1.26   2.65 / 1.35   3.06 / 1.56
# A student is better than plain DDIM with as many steps, most at one step (CD -4 %), and still a little worse than
# DDIM-10 (+1.5 to +2.2 %), with more points over 12 m near the path. On the test heads against DDPM-1000
# (benchmarks/RESULTS.md) two steps are 181-213x faster at +2.7-3.2 % CD: short of issue 28's 2 %, so DDIM-10 stays
# the default and the students are `sampler: distilled`. With stage 1, the prior and the clips costing about two
# network steps, four student steps could not be 200x faster than DDPM-1000 however good. A first run from an 8-step teacher (3 rounds of 600
# iterations, 2 threads) gave the same students to within 0.01 m (student 4: 4.07 / 3.33, student 2: 4.11 / 3.36,
# student 1: 4.13 / 3.37).
# Where the students lose (every 8th validation block, 10 blocks, 1.5 km, draw 0; the shipped checkpoint and
# students, the code at 9d21c38; CD [m] Mode 1 / Mode 3, towers [%] Mode 1 / Mode 3, ground truth 0.34):
#                 DDPM 1000    DDIM 32      DDIM 16      DDIM 10      student 4    student 2    student 1
#   CD            2.87 / 1.83  2.89 / 1.83  2.90 / 1.84  2.91 / 1.84  2.94 / 1.85  2.97 / 1.87  2.99 / 1.88
#   towers        1.77 / 0.75  1.80 / 0.74  1.86 / 0.76  1.92 / 0.78  2.24 / 0.92  2.41 / 1.00  2.71 / 1.15
# Few steps lose the spread within a band: on drive 0010's first block (Mode 1) the points within 10 m of the path
# standing 6-10 m up fall from 6.4 % of all (DDPM) to 4.5 % (student 2) and those 12-17 m up rise from 1.3 to 2.0 %:
# each band's points gather about its middle. Tried and not kept (not in the code): the students with DDIM eta 1
# (student 2: 2.99 / 1.89, towers 2.82 / 1.14; student 4: 2.96 / 1.87); a two-step student distilled from the
# checkpoint's own DDIM-16 in one round (8 teacher steps per student step, 600 iterations at 1e-4, 20 min on one
# thread): 2.98 / 1.88, towers 2.30 / 0.95, no better than the four rounds; the shipped two-step student polished by
# 1000 more such iterations at 5e-5 (30 min): 2.95 / 1.86, towers 2.28 / 0.93, a third of the gap to DDPM-1000 closed
# in each mode (+2.8 / +1.6 % against +3.5 / +2.2 %). Longer polishing may close it; a student that keeps the spread
# (a loss on the distribution of heights in each band rather than on each point) is the other way.
# Tried and not kept (not in the code): the four rounds again with each student's height targets paired by rank with
# its own estimates within each group and band (a set loss: the student is taught the teacher's heights, not which
# point goes where; on the last step of each round, or on every step). The losses of the first two rounds came
# within 0.3 % of the shipped run's (16 -> 8 at 300 iterations: 0.0842 / 0.0838 against 0.0842): the student already
# keeps the teacher's order, so the spread it loses is not a pairing problem; stopped there.
