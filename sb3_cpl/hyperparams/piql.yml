# rl-zoo3 hyperparameters of P-IQL (reward model, then IQL): python train.py --algo piql --env <id>.
# n_timesteps counts gradient steps: reward_steps of the reward model, then IQL. Paper: 50k reward steps, 500k in all.
default: &default
  n_timesteps: 10000
  policy: MlpPolicy
  pref_data: auto
  learning_rate: 0.0003
  batch_size: 32
  iql_batch_size: 256
  reward_steps: 2000
  expectile: 0.7
  beta: 0.3333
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
  n_timesteps: 2000
  pref_data: toy
  reward_steps: 1000
  policy_kwargs: "dict(net_arch=[64, 64])"
