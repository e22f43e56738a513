# The best learner measured so far (ours), merged over paper.yaml:
#   scripts/feddpr train --config ros2_ws/src/feddpr_core/feddpr_core/presets/learner.yaml
# and the "learner" experiment of scripts/feddpr reproduce. Each key is an option of ours;
# docs/learning.md ("What the policy's output means") gives what each buys, measured.
method:
  policy_objective: clip       # PPO-Clip instead of PPO-Penalty
ppo:
  optimizer: adam
  learning_rate: 0.0003
  episodes_per_iteration: 2
  action_space: velocity       # the output is a velocity command: zero holds a hover
  shield: obstacles            # moves into an observed no-fly disc are replaced
  initial_log_std: -1.5        # std 0.22 of V_max: velocity noise of 4.5 m/s
fl:
  eval_episodes: 10            # every evaluation on the ten held-out layouts
  eval_interval: 10
