# State of one UAV after a simulation step.
# Positions and velocities are in the ENU world frame (REP 103: x east, y north, z up), SI units.
# Each UAV flies over its own L x L task area; area j's south-west corner sits at
# area_origin in the world frame.

std_msgs/Header header              # stamp: node clock when the step was published; frame_id: world frame ("map")
uint32 uav_id                       # 1-based UAV index j
uint32 episode                      # 0-based episode index of the run
uint32 step                         # steps taken in this episode (0 right after reset)
bool done                           # true when the episode is over (step == episode_steps)
bool active                         # false while the UAV's agent is lost: it hovers, actions ignored
geometry_msgs/Point position        # m, ENU world frame (z = flight altitude)
geometry_msgs/Vector3 velocity      # m/s, ENU world frame
geometry_msgs/Point area_origin     # m, ENU world frame, south-west corner of this UAV's task area
float64 area_size                   # m, side L of the square task area
float64 rotor_area                  # m^2, rotor disc area A_j (eq. 1)
float64 coverage_radius             # m, coverage radius R_j (eq. 2)
float64 max_acceleration            # m/s^2, maximum acceleration a_j (eq. 3)
float64 power                       # W, flight power P(|v|) during the step (eq. 6)
float64 energy                      # J, energy consumed in the step
float64 data_processed              # byte, data offloaded and processed in the step (1 KB = 1000 byte)
uint32 num_served                   # UEs served in the step (<= K_max)
float64 mean_aoi_served             # s, mean AoI over UEs served at least once (paper's definition)
float64 mean_aoi_all                # s, mean AoI over all UEs of the task area
bool collision                      # true when the step's move hit a no-fly zone
float64 reward                      # dimensionless, eq. (10)
float32[] observation               # dimensionless, the policy's input (docs/simulator.md)
