rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 709504830
  starting_time:
    nanoseconds_since_epoch: 1797087862384510942
  message_count: 371
  topics_with_message_count:
    - topic_metadata:
        name: /aod/episode
        type: bilinear_aod_interfaces/msg/EpisodeEvent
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
        type_description_hash: RIHS01_278c7efae911e97de6fe5904fe36881acca8b60f132cbcfd411484e408885e65
      message_count: 79
    - topic_metadata:
        name: /aod/view_request
        type: bilinear_aod_interfaces/msg/ViewRequest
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
        type_description_hash: RIHS01_c7cf3f485be6fc87beb37d69e0b9aa3e0c2a6df2514318d220a5bde58f203910
      message_count: 6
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
      message_count: 73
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
      message_count: 73
    - topic_metadata:
        name: /aod/detection
        type: bilinear_aod_interfaces/msg/Detection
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
        type_description_hash: RIHS01_06dae822d7ad3abb12c7616658cef65afd399b7aee0b1a4133c4f78ea90b1ba6
      message_count: 73
    - topic_metadata:
        name: /aod/next_view
        type: bilinear_aod_interfaces/msg/NextView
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
        type_description_hash: RIHS01_f4998cc3c06fd34a2ccbbb15233c32c7e7c5b4547696532f46dab60666ddd800
      message_count: 67
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
    - synth3_random_0.mcap
  files:
    - path: synth3_random_0.mcap
      starting_time:
        nanoseconds_since_epoch: 1797087862384510942
      duration:
        nanoseconds: 709504830
      message_count: 371
  custom_data: ~
  ros_distro: jazzy
