rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 377000000
  starting_time:
    nanoseconds_since_epoch: 1001000000
  message_count: 1134
  topics_with_message_count:
    - topic_metadata:
        name: /aod/image
        type: sensor_msgs/msg/Image
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 10
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47
      message_count: 378
    - topic_metadata:
        name: /aod/viewpoint
        type: bilinear_aod_interfaces/msg/Viewpoint
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 10
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_4e716f321f4d463777a0dcc5236f5dae0c6bdaebc62f1ae2b8793aad81bb2a45
      message_count: 378
    - topic_metadata:
        name: /aod/ground_truth
        type: std_msgs/msg/String
        serialization_format: cdr
        offered_qos_profiles:
          - history: keep_last
            depth: 10
            reliability: reliable
            durability: volatile
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 9223372036
              nsec: 854775807
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
      message_count: 378
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - synth3_scenes_0.mcap
  files:
    - path: synth3_scenes_0.mcap
      starting_time:
        nanoseconds_since_epoch: 1001000000
      duration:
        nanoseconds: 377000000
      message_count: 1134
  custom_data:
    bilinear_aod.kind: scene_bag
    bilinear_aod.scenes: "000001,000002,000003"
  ros_distro: jazzy
