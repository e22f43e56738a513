# ROS parameters for every node of a training graph (ros2 launch feddpr_server train.launch.py,
# or --ros-args --params-file with ros2 run). The defaults are the paper's Table 2
# (feddpr_core/paper.yaml); set here only what differs, as dotted config keys, e.g.
#   method: {name: fedavg}
#   fl: {rounds: 50, seed: 3}
#   env: {k_max: 12}
# or load a whole feddpr YAML (the learner preset, your own) with config_file.
/**:
  ros__parameters:
    config_file: ""
