rosbag2_bagfile_information:
  compression_format: zstd
  compression_mode: message
  custom_data: null
  duration:
    nanoseconds: 16000000000
  files:
  - duration:
      nanoseconds: 16000000000
    message_count: 560
    path: sweep_db3.db3
    starting_time:
      nanoseconds_since_epoch: 50020000000
  message_count: 560
  relative_file_paths:
  - sweep_db3.db3
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 50020000000
  storage_identifier: sqlite3
  topics_with_message_count:
  - message_count: 401
    topic_metadata:
      name: /rail/position
      offered_qos_profiles: []
      serialization_format: cdr
      type: std_msgs/msg/Float64
      type_description_hash: 
        RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a
  - message_count: 159
    topic_metadata:
      name: /scan
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/LaserScan
      type_description_hash: 
        RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828
  version: 9
