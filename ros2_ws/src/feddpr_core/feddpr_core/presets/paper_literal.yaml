# The paper's literal learning settings (Table 2 and the text), merged over paper.yaml:
#   load_config("ros2_ws/src/feddpr_core/feddpr_core/presets/paper_literal.yaml")
#   python -m feddpr_server.trainer --config .../presets/paper_literal.yaml --out DIR
# Only the ppo/method keys whose defaults deviate from the paper are listed.
# Measured (docs/learning.md): with these the policy does not learn on FleetWorld.
ppo:
  learning_rate: 0.0005        # SGD 5e-4 (Table 2)
  grad_clip_mode: joint        # one clip norm 5.0 over the whole gradient
  reward_scale: 1.0            # unscaled returns
  initial_log_std: 0.0         # unspecified in the paper; std 1 (the former default)
  eval_action: mean            # deterministic mean-action evaluation (the former default)
