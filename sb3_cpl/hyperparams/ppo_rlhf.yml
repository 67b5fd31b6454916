# rl-zoo3 hyperparameters of the RLHF baseline (learned reward + KL to a BC reference, SB3 PPO).
# n_timesteps counts ONLINE environment transitions (the offline reward-model and BC stages come first).
# The rebuttal's runs used beta_kl in {1, 2, 5} and 3.84M transitions.
default: &default
  n_timesteps: 100000  # online environment transitions
  policy: MlpPolicy
  pref_data: auto
  beta_kl: 2.0
  reward_steps: 5000
  bc_steps: 5000
  n_steps: 2048
  batch_size: 64
  learning_rate: 0.0003
  policy_kwargs: "dict(net_arch=[256, 256])"

bin-picking-v3:
  <<: *default
  pref_data: bin-picking-dense

bin-picking-v2:
  <<: *default
  pref_data: bin-picking-dense

button-press-v3:
  <<: *default
  pref_data: button-press-dense

button-press-v2:
  <<: *default
  pref_data: button-press-dense

door-open-v3:
  <<: *default
  pref_data: door-open-dense

door-open-v2:
  <<: *default
  pref_data: door-open-dense

drawer-open-v3:
  <<: *default
  pref_data: drawer-open-dense

drawer-open-v2:
  <<: *default
  pref_data: drawer-open-dense

plate-slide-v3:
  <<: *default
  pref_data: plate-slide-dense

plate-slide-v2:
  <<: *default
  pref_data: plate-slide-dense

sweep-into-v3:
  <<: *default
  pref_data: sweep-into-dense

sweep-into-v2:
  <<: *default
  pref_data: sweep-into-dense

PointGoal-v0:
  <<: *default
  n_timesteps: 20480
  pref_data: toy
  reward_steps: 1000
  bc_steps: 1000
  gamma: 0.95
  learning_rate: 0.001
  beta_kl: 0.5
  policy_kwargs: "dict(net_arch=[64, 64])"
