rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 16850000000
  files:
  - duration:
      nanoseconds: 16850000000
    message_count: 364
    path: stop_and_go_db3.db3
    starting_time:
      nanoseconds_since_epoch: 100002000000
  message_count: 364
  relative_file_paths:
  - stop_and_go_db3.db3
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 100002000000
  storage_identifier: sqlite3
  topics_with_message_count:
  - message_count: 338
    topic_metadata:
      name: /joint_states
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 26
    topic_metadata:
      name: /scan
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/LaserScan
      type_description_hash: 
        RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828
  version: 9
