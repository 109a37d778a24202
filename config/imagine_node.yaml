# ROS 2 parameters of imagine_node:
#   ros2 run gdm_ros imagine_node --ros-args --params-file config/imagine_node.yaml
# Keyed `/**` so that they apply under any node name and namespace (-r __node:=... -r __ns:=/robot1).
# Every parameter mirrors a field of the typed configuration (gdm_ros/config.py); the same checks apply and an
# invalid value stops start-up with a one-line error naming the parameter. mode, steps and width may be changed
# while the node runs (ros2 param set /imagine_node mode 2); the others are read-only (ros2 param describe shows
# each parameter's type, range and constraints).
/**:
  ros__parameters:
    # --- inputs and frames ---
    path_source: path          # path: nav_msgs/Path on `path` (full history or sliding window); odom: `odom`
    map_frame: ''              # frame of the poses and of the map; '' adopts the frame of the first message
    base_frame: base_link      # the robot frame the poses describe; sparse data in it is placed by the pose
    # Sensors whose data (PointCloud2 on `sparse_points`, sensor_msgs/Range on range_topics) is not in the
    # map frame: one frame per entry and [x y z roll pitch yaw] (m, rad; relative to base_frame) per frame,
    # flattened. tf2 has no wheel outside a ROS install, so mountings are parameters here.
    # Example: a roof LiDAR and one ultrasonic sensor at the front left corner, yawed 45 degrees.
    #   sensor_frames: [velodyne, us_front_left]
    #   sensor_mountings: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0,   3.7, 0.8, 0.5, 0.0, 0.0, 0.785]
    #   range_topics: [ultrasonic/front_left]
    max_jump: 20.0             # a pose farther than max_jump + max_speed * min(dt, max_gap) from the last accepted
    max_speed: 40.0            #   one is rejected [m, m/s]: a pause in the input is driving, a jump at one stamp is not
    max_gap: 5.0               # ... and a teleport after a long pause is a jump too [s]
    reanchor_distance: 30.0    # rejected poses consistent over this distance start a new track segment [m]
    correction_tolerance: 0.05 # a known pose re-sent moved farther (or turned farther) is a loop-closure
    correction_heading: 0.01   #   correction the map follows [m, rad]
    max_correction: 100.0      # a correction moving a pose farther is rejected [m]
    correction_bend: 0.5       # a tile no rigid motion fits this closely after a correction is imagined again [m]
    max_sparse_points: 50000   # sparse returns used per tile at most (evenly thinned; bounded work per tile)
    sparse_per_cell: 2         # of them, at most this many per 1 m cell are kept exactly (highest and lowest)
    sparse_min_range: 0.75     # returns nearer to their sensor are dropped (the vehicle); (0, 0, 0) always is [m]
    # --- stage 1: the corridor of group centroids ---
    mode: 1                    # 1 fixed width, 2 random width in width_range, 3 width from sparse returns
    width: 20.0                # half-width of Mode 1 and the Mode 3 fallback [m]
    width_range: [15.0, 35.0]  # Mode 2 half-width interval [m]
    ground_offset: 1.73        # height of the pose frame above the road [m]
    # --- stage 2: the denoiser ---
    model: checkpoint          # checkpoint: the group diffusion model; none: the stage-1 baseline (no network)
    checkpoint: ''             # '' uses the checkpoint shipped with the package
    model_threads: 1           # torch threads of the worker; 1 leaves a core to the executor (0: torch default)
    sampler: ddim              # ddim | dpmsolver | ddpm | distilled (the checkpoint's few-step students)
    steps: 10                  # ddim/dpmsolver: any; distilled: a student's step count (shipped: 8, 4, 2, 1)
    points_per_meter: 333.3    # paper density: 50,000 points per 150 m; at most 2 GiB / (600 B x
                               #   min(max_tiles_per_run x tile_length, 150 m)): 29,826 with these values
    seed: 0                    # tile k uses seed + k
    # --- the vehicle: the volume it swept along the path is known to be free ---
    free_driven_volume: true   # the sampler keeps points out of that volume (they land on the road)
    vehicle_half_width: 1.5    # [m] either side of the path
    vehicle_height: 2.5        # [m] above the road
    # --- tiles and outputs ---
    tile_length: 30.0          # path length per tile [m]
    lookahead: 10.0            # track needed past a tile end before it is imagined [m]
    max_tiles_per_run: 4       # a worker that fell behind joins up to this many due tiles into one generation
    max_map_points: 2000000    # above it, imagined_map is published voxel-downsampled (the full map is kept)
    publish_voxel: 0.5         # voxel of that downsampled view [m]
    map_period: 2.0            # imagined_map at most this often (tiles never wait) [s]; 0: after every tile
    output_dir: .              # ~/save_map writes imagined_map_<time>.ply here
    save_on_shutdown: false
    journal: ''                # map journal folder (rosbag2, mcap): every tile appended, restored at start; '': none
