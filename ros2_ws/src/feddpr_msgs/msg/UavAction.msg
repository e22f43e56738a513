# Acceleration command of one UAV for one simulation step.

std_msgs/Header header              # stamp: when the agent sent it; frame_id: world frame ("map")
uint32 uav_id                       # 1-based UAV index j
uint32 episode                      # episode the action belongs to (stale ones are dropped)
uint32 step                         # step the action is for: the FleetState.step it answers
float32[2] acceleration             # dimensionless, [-1, 1] per axis (east, north); times
                                    # max_acceleration gives m/s^2; out-of-range values are clipped
