# State of one vehicle's bridge (feddpr_bridge): what it sends the autopilot and why.

std_msgs/Header header              # stamp: bridge node clock; frame_id: the vehicle's area frame
uint32 uav_id                       # 1-based UAV index j whose policy flies this vehicle
string stack                        # mavros | ardupilot | as2 | px4
bool enabled                        # false: no setpoint is sent (the pilot or autopilot flies)
string mode                         # "disabled" | "policy" | "hold"
string[] reasons                    # why held or capped now (stale_state, geofence, no_fly, ...)
float64 state_age                   # s since the last vehicle state (-1: none yet)
float64 action_age                  # s since the last policy action (-1: none yet)
geometry_msgs/Point position        # m, task-area frame (ENU, origin at the area's SW corner)
geometry_msgs/Vector3 velocity_setpoint  # m/s, task-area ENU, the last setpoint sent
uint32 interventions                # setpoint ticks held or capped by the safety layer, total
uint32 refused                      # states and actions refused (non-finite, malformed), total
