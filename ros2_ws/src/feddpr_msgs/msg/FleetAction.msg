# Lockstep training channel, agent process -> sim: the actions of every UAV one agent process
# drives, for one simulation step, in one message. Any other controller may keep using the
# per-UAV UavAction topics; the sim accepts both.

std_msgs/Header header              # stamp: when the agent process sent it; frame_id: world frame ("map")
uint32 episode                      # episode the actions belong to (stale ones are dropped)
uint32 step                         # step the actions are for: the FleetObservation.step they answer
uint32[] uav_ids                    # 1-based UAV ids, the row order of acceleration
float32[] acceleration              # dimensionless, row-major (len(uav_ids), 2): [-1, 1] per axis
                                    # (east, north); times max_acceleration gives m/s^2; clipped
