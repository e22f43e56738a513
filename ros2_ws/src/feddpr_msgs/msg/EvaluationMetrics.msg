# Evaluation of the global policy on held-out obstacle layouts (every eval_interval rounds).

std_msgs/Header header              # stamp: wall-clock time of the evaluation
uint32 round                        # FL round of the evaluated global model
string method                       # FL method name
float64 energy_efficiency           # kbit/J, fleet eq. (8)
float64 average_aoi                 # s, fleet mean AoI over served UEs (paper's definition)
float64 average_aoi_all             # s, fleet mean AoI over all UEs
float64 cumulative_reward           # dimensionless, mean over UAVs of the episode return
uint32[] uav_ids                    # 1-based, order of the per-UAV arrays
float64[] uav_energy_efficiency     # kbit/J, per UAV
float64[] uav_average_aoi           # s, per UAV
float64[] uav_cumulative_reward     # dimensionless, per UAV
