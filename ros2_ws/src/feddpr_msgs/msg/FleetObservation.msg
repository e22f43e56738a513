# Lockstep training channel, sim -> agent processes: every UAV's observation and reward after
# one simulation step (or after a reset, step = 0), in one message per step. An agent process
# reads the rows of its own UAVs; the per-UAV UavState topics carry the same numbers for users.

std_msgs/Header header              # stamp: node clock when the step was published; frame_id: world frame ("map")
uint32 episode                      # 0-based episode index of the run
uint32 step                         # steps taken in this episode (0 right after reset)
bool done                           # true when the episode is over (step == episode_steps)
string run_id                       # the run the sim follows ('' until it hears its server):
                                    # agents ignore observations of another run
string config_hash                  # config_hash of the sim's env and fl sections: agents
                                    # ignore observations of a sim configured otherwise
uint32[] uav_ids                    # 1-based UAV ids, the row order of the arrays below
bool[] active                       # per UAV: false while its agent is lost (it hovers)
float64[] reward                    # dimensionless, eq. (10) per UAV for the step just taken (0 at reset)
uint32 obs_dim                      # features per observation row
float32[] observation               # dimensionless, row-major (len(uav_ids), obs_dim): the policy inputs
# The exact state and the step's outcome, for clients that plan their own flight (the target
# critic: filled with fl.learner target_critic, empty otherwise), in the task-area frame (ENU,
# origin at the area's south-west corner, as UavState.area_origin gives it in the world frame):
float64[] position                  # m, row-major (len(uav_ids), 2): each UAV after the step
float64[] velocity                  # m/s, row-major (len(uav_ids), 2)
float64[] energy                    # J, each UAV's propulsion energy in the step just taken (0 at reset)
float64[] data                      # kbit, data each UAV offloaded in the step just taken (0 at reset)
TaskArea[] areas                    # at step 0 only (empty at every other step): each UAV's map
                                    # for the episode, in uav_ids order
