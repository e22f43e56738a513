# The paper's Table 2 (FedDPR), the defaults of every feddpr run.
# Units: metres, seconds, m/s, KB (kilobytes of data), J. Where the paper is silent the value
# is ours and marked "ours"; docs/simulator.md (env) and docs/learning.md (ppo, fl, method)
# say why each was chosen.
env:
  map_size_m: 300.0            # L x L task area per UAV
  num_uavs: 10                 # J
  num_ues: 50                  # N_UE per area, stationary
  obstacles_min: 10            # N_obs in [10, 20], re-drawn each episode
  obstacles_max: 20            # upper end of N_obs
  obstacle_radius_min_m: 8.0   # ours: no-fly zones are discs of radius 8-20 m
  obstacle_radius_max_m: 20.0  # m, largest no-fly radius
  episode_steps: 150           # T
  step_s: 1.0                  # delta t
  max_speed_mps: 20.0          # V_max (cap on the speed's norm)
  heterogeneity_alpha: 0.03    # alpha
  ue_data_per_step_kb: 10.0    # KB each UE generates per step
  data_per_service_kb: 50.0    # KB a UAV processes per served UE and step
  k_max: 10                    # K_max
  service_rule: paper          # paper | backlog
  reward_task_weight: 10.0     # w_t of eq. (10), per served UE
  reward_energy_weight: 0.01   # w_E of eq. (10), per J
  reward_aoi_weight: 1.0       # w_A of eq. (10), per s of mean AoI
  reward_collision_weight: 100.0  # w_c of eq. (10), per collision
  observed_obstacles: 5        # ours
  ue_layout_seed: 12345        # ours
  ue_layout: fixed             # ours: fixed (one layout per area) | per_episode (unseen at eval)
ppo:
  policy_hidden: [100, 50, 25] # actor hidden layer widths
  value_hidden: [64, 64]       # critic hidden layer widths
  learning_rate: 0.02          # SGD; ours (paper 5e-4: KL ~5e-6/iter, no learning). docs/learning.md
  batch_size: 64               # minibatch size (transitions)
  epochs: 5                    # passes over each iteration's data
  gamma: 0.99                  # discount factor
  gae_lambda: 0.98             # GAE lambda
  max_grad_norm: 5.0           # gradient-norm clip
  grad_clip_mode: separate     # ours: separate | joint (joint is the literal setting)
  value_coef: 0.5              # critic loss weight
  normalize_advantages: true   # per-minibatch advantage normalisation
  kl_target: 0.003             # PPO-Penalty KL target d_targ
  kl_beta_init: 1.0            # PPO-Penalty initial beta
  kl_beta_factor: 2.0          # beta is multiplied/divided by this
  kl_beta_min: 1.0e-8          # ours: beta clamp
  kl_beta_max: 20.0            # ours: beta clamp
  clip_ratio: 0.2              # PPO-Clip epsilon
  initial_log_std: -0.5        # ours (unspecified in the paper): std 0.61; 0.0 wanders more
  episodes_per_iteration: 1    # episodes per local PPO iteration
  reward_scale: 0.001          # ours: rewards x this before GAE (value targets only); 1.0 = literal
  eval_action: sample          # ours: sample (seeded noise) | mean
  optimizer: sgd               # sgd (the paper's) | adam (ours)
  log_std_max: .inf            # ours: bound on the policy's log-std (.inf = none, the paper)
  init_from: none              # ours: none (random theta0, the paper) | a scripted policy to clone
  bc_episodes: 20              # ours: demonstration episodes for init_from
  bc_epochs: 20                # ours: cloning epochs for init_from
  adam_beta1: 0.9              # ours: Adam moments (optimizer adam)
  adam_beta2: 0.999            # ours
  adam_eps: 1.0e-8             # ours
  action_space: acceleration   # ours: acceleration (the paper's) | velocity | position (waypoint)
                               #   | dash_residual | dash_detour | kmax_offset (docs/learning.md)
  shield: none                 # ours: none (the paper's) | obstacles (refuse moves into seen discs)
  value_warmup_rounds: 0       # ours: rounds in which only the critic learns
fl:
  rounds: 300                  # R
  local_iterations: 3          # I
  min_clients: 10              # full participation
  round_deadline_s: 600.0      # s, a round closes here with >= min_clients uploads
  eval_interval: 5             # rounds between evaluations of the global model
  eval_episodes: 1             # held-out episodes per evaluation
  eval_seed: 1000000           # first held-out episode seed
  seed: 0                      # seed of everything
  aggregation: fedavg          # ours beside eq. (11): norm_bound | median | trimmed_mean | krum | multi_krum
  trim_fraction: 0.2           # ours: trimmed_mean drops this share at each end, per coordinate
  byzantine_clients: 1         # ours: krum / multi_krum tolerate this many poisoned clients
  norm_bound_factor: 2.0       # ours: norm_bound keeps update norms <= this x the round's median
  learner: ppo                 # ours: ppo (the paper's policy) | target_critic (presets/critic.yaml)
method:
  name: feddpr                 # feddpr | fedavg | fedprox | fedkl | fmarl
  fedprox_mu: 0.001            # FedProx mu
  mu_local: 0.001              # FedDPR mu_local (toward the client's last local model)
  mu_global_schedule: linear   # linear | constant | variance_adaptive
  mu_global_init: 0.005        # FedDPR mu_global at round 0
  mu_global_final: 0.0001      # FedDPR mu_global after anneal_rounds
  anneal_rounds: 150           # rounds of the mu_global anneal
  mu_global_spread_ema: 0.8    # ours: variance_adaptive smoothing (docs/server.md)
  fedkl_sigma_init: 0.5        # FedKL sigma_j at round 0
  fedkl_sigma_target: 0.1      # FedKL target of mean sqrt(KL(pi_global || pi))
  fedkl_sigma_factor: 1.5      # FedKL sigma adaptation factor
  fedkl_sigma_min: 0.001       # ours: sigma clamp
  fedkl_sigma_max: 10.0        # ours: sigma clamp
  fmarl_decay: 0.98            # FMARL lambda_dc: step k of a round is scaled by this^k
  policy_objective: method     # ours: method (the paper's per-method choice) | penalty | clip
