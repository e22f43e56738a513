# Age of information of every UE in one UAV's task area.

std_msgs/Header header              # stamp: node clock when the step was published; frame_id: world frame ("map")
uint32 uav_id                       # 1-based UAV whose task area this is
uint32 episode                      # 0-based episode index
uint32 step                         # step of the episode
geometry_msgs/Point[] ue_positions  # m, ENU world frame, ground UEs (z = 0)
float64[] aoi                       # s, AoI of each UE, same order as ue_positions
bool[] served                       # true where the UE was served in this step
bool[] ever_served                  # true where the UE was served at least once this episode
float64 mean_aoi_served             # s, mean over UEs served at least once
float64 mean_aoi_all                # s, mean over all UEs
