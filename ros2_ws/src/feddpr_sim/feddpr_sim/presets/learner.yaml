# The best learner measured so far (ours), merged over paper.yaml:
#   scripts/feddpr train --config ros2_ws/src/feddpr_sim/feddpr_sim/presets/learner.yaml
# Each key is an option of ours; docs/learning.md gives what each buys (100 rounds, seed 0,
# ten held-out layouts): PPO-Clip instead of PPO-Penalty, EE 15.0 -> 17.2 (FedDPR); Adam at
# 3e-4, 15.0 -> 17.3; both with two episodes per local iteration, 19.35 (reward 5,054).
# 300 rounds, seeds 0 / 1: held-out EE 20.09 / 19.87, reward 5,136 / 5,359, still below the
# densest_hover floor (EE 21.6, reward 9,876): the policy collides 260-320 times an episode.
method:
  policy_objective: clip
ppo:
  optimizer: adam
  learning_rate: 0.0003
  episodes_per_iteration: 2
