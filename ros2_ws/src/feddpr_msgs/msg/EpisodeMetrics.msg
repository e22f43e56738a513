# Metrics of one finished simulation episode (published by the sim node when it ends).
# The server averages the episodes of a round into its training curve.

std_msgs/Header header              # stamp: node clock when the episode ended
uint32 episode                      # 0-based episode index of the run
float64 energy_efficiency           # kbit/J, fleet eq. (8) over the episode
float64 average_aoi                 # s, fleet time-average of the served-set mean AoI
float64 average_aoi_all             # s, fleet time-average of the all-UE mean AoI
float64 cumulative_reward           # dimensionless, mean over UAVs of the episode return
float64 energy_j                    # J, the fleet's propulsion energy over the episode
float64 data_kbit                   # kbit, data the fleet offloaded (EE = data_kbit / energy_j)
uint32 collisions                   # no-fly zone entries of the fleet over the episode
uint32[] uav_ids                    # 1-based, order of the per-UAV arrays
bool[] uav_active                   # false for UAVs whose agent was lost at the end
float64[] uav_energy_efficiency     # kbit/J, per UAV
float64[] uav_average_aoi           # s, per UAV
float64[] uav_cumulative_reward     # dimensionless, per UAV
float64[] uav_energy_j              # J, per UAV (a battery budget's figure)
float64[] uav_data_kbit             # kbit, per UAV
uint32[] uav_collisions             # per UAV
