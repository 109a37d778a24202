rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    gdm_ros.child_frame_id: base_link
    gdm_ros.format: kitti360
    gdm_ros.frame_id: map
    gdm_ros.ground_offset: '2.2029774176'
    gdm_ros.ground_offset_source: gdm_world.yaml
    gdm_ros.source: 'KITTI-360 /tmp/gdm_demo_y5in_xrn/root drive 2013_05_28_drive_0042_sync,
      poses.txt (T_world_imu), stamps: timestamps.txt'
    gdm_ros.sparse: 50 points per 150 m drawn over the map (0.5 m voxels), seed 
      0, range 3-80 m, lateral <= 40 m
  duration:
    nanoseconds: 65800000000
  files:
  - duration:
      nanoseconds: 65800000000
    message_count: 1389
    path: bag.mcap
    starting_time:
      nanoseconds_since_epoch: 1369728000000000000
  message_count: 1389
  relative_file_paths:
  - bag.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1369728000000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 659
    topic_metadata:
      name: /path
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: nav_msgs/msg/Path
      type_description_hash: 
        RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b
  - message_count: 624
    topic_metadata:
      name: /odom
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: nav_msgs/msg/Odometry
      type_description_hash: 
        RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0
  - message_count: 106
    topic_metadata:
      name: /sparse_points
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 10
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/PointCloud2
      type_description_hash: 
        RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5
  version: 9
