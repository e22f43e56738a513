# The federated target critic (ours), merged over paper.yaml:
#   scripts/feddpr train --config ros2_ws/src/feddpr_core/feddpr_core/presets/critic.yaml
# Each client learns the linear critic of feddpr_agents/target_critic.py instead of a PPO
# policy: at each episode's start every UAV chooses its target among the candidates (the
# critic's best EE-safe one, a random one 30 % of the time while training) and flies there
# as the kmax_dash floor does; after the round's one episode it fits its critic under the
# method's local objective (fedavg, fedprox or feddpr), and the server aggregates as for PPO.
# docs/learning.md ("A federated critic above kmax_dash") has what it buys, measured.
fl:
  learner: target_critic
  rounds: 200                  # the study's rounds (scripts/target_critic.py)
  eval_episodes: 10            # every evaluation on the ten held-out layouts
  eval_interval: 10
