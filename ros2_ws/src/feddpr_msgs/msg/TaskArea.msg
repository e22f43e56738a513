# One UAV's map for an episode: where its ground UEs are and its no-fly zones, in the
# task-area frame (ENU, origin at the area's south-west corner; z = 0 is the ground). Sent with
# the episode's first FleetObservation; UEs are stationary within an episode.

uint32 uav_id                       # 1-based UAV whose task area this is
float64[] ue_positions              # m, row-major (N, 2): east, north of each UE
float64[] no_fly_centres            # m, row-major (M, 2): centre of each no-fly disc
float64[] no_fly_radii              # m, (M,): radius of each no-fly disc
