# The whole fleet after one simulation step (or after a reset, step = 0).

std_msgs/Header header              # stamp: node clock when the step was published; frame_id: world frame ("map")
uint32 episode                      # 0-based episode index of the run
uint32 step                         # steps taken in this episode (0 right after reset)
uint32 episode_steps                # T, steps per episode
float64 step_duration               # s, delta t of one step
bool done                           # true when step == episode_steps: the episode is over
UavState[] uavs                     # one entry per UAV, ordered by uav_id
