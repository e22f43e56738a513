# Published by the federated server after every aggregation (transient-local: late joiners get it).

std_msgs/Header header              # stamp: wall-clock time of the aggregation
uint32 round                        # completed FL rounds; the global model now belongs to this round
uint32 total_rounds                 # R
string method                       # FL method name (feddpr, fedavg, fedprox, fedkl, fmarl)
float64 mu_global                   # dimensionless, mu_global(round) sent with the next model
uint32[] participants               # 1-based UAV ids aggregated in the last round
uint32 num_expected                 # clients expected per round
bool partial                        # true when the round closed at its deadline without everyone
uint64 bytes_down                   # byte, model bytes sent to clients in the last round
uint64 bytes_up                     # byte, model bytes received from clients in the last round
uint64 bytes_total                  # byte, all model bytes exchanged since round 0
float64 round_duration              # s, wall time of the last round
float64 train_energy_efficiency     # kbit/J, fleet, mean over the last round's local episodes
float64 train_average_aoi           # s, same episodes
float64 train_cumulative_reward     # dimensionless, same episodes
bool finished                       # true once round == total_rounds and the run is written
string global_model_checksum        # SHA-256 hex of the new global model
string run_id                       # this run's id (16 hex digits): nodes follow one run and
                                    # ignore the statuses of any other (a second server)
string config                       # the server's configuration as JSON, flat dotted keys
                                    # ({"env.k_max": 10, ...}): every node checks its own against it
