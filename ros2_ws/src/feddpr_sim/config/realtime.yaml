# ROS parameters of the real-time sim (ros2 launch feddpr_sim sim.launch.py). The world is
# the paper's Table 2 (feddpr_core/paper.yaml); set config keys here as in
# feddpr_server/config/train.yaml, e.g.  env: {num_uavs: 2, map_size_m: 200.0}
/**/uav_mec_sim:
  ros__parameters:
    config_file: ""
    monitoring_every_steps: 1     # odom, AoI and markers every step (while subscribed)
