"""The QoS of every feddpr topic, in one place (the nodes, the launcher and tests use these).

Each profile is named by what it carries; README.md's table of the graph lists them per topic.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def _reliable(depth: int, latched: bool = False) -> QoSProfile:
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                  else DurabilityPolicy.VOLATILE))


# fleet_observation: the lockstep channel. Transient-local so a late agent gets the latest
# steps; depth 4 so a step's done message survives the next episode's first step.
LOCKSTEP_OBSERVATION = _reliable(4, latched=True)
# uav_<j>/state: volatile, as it is not published every step while nobody listens (a cached
# sample would be stale); a new listener gets the current step from the sim instead.
UAV_STATE = _reliable(1)
# fleet_action, uav_<j>/action, fleet_state (lockstep; real time uses sensor data for actions)
COMMAND = _reliable(10)
# round_status: the latest status for any late joiner (the sim ends on finished: true).
ROUND_STATUS = _reliable(1, latched=True)
# evaluation: the last few evaluations for a late joiner.
EVALUATION = _reliable(10, latched=True)
# episode_metrics: a restarted server must still get the episodes of its open round.
EPISODE_METRICS = _reliable(100, latched=True)
# get_global_model, upload_update: an agent process has a request in flight for each of its
# UAVs at once (50 at 50 UAVs). The services' default depth of 10 let later requests
# overwrite earlier ones before they were acknowledged on a slow link, and a
# 50-UAV run across hosts stalled (docs/benchmarks.md, bench_links); one slot per possible
# call.
SERVICES = _reliable(1000)
