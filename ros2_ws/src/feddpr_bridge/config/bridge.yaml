# Parameters of every feddpr bridge node (ros2 launch feddpr_bridge bridge.launch.py uses
# this file; `ros2 param describe /feddpr/uav_1/bridge <name>` says what each means).
# The env.* keys must be the ones the policy was trained with: area size, V_max, step and the
# fleet's heterogeneity (a_j of each UAV) come from them.
/**:
  ros__parameters:
    env.map_size_m: 300.0
    env.max_speed_mps: 20.0
    env.step_s: 1.0
    env.heterogeneity_alpha: 0.03
    altitude_m: 100.0          # m above each vehicle's home, held while the policy flies
    fence_margin_m: 10.0       # m kept inside the task area's edges
    deadline_s: 0.5            # s: older state (action: step_s + this) -> hover hold
    rate_hz: 20.0              # Hz, least setpoint rate
    no_fly_zones: [0.0]        # flat [x, y, radius, ...] in the task area; [0.0] = none
