# rl-zoo3 hyperparameters of PT (Preference Transformer reward model + IQL): python train.py --algo pt --env <id>.
# n_timesteps counts gradient steps: the reward model alone for the first reward_steps (PT's two stages,
# reward_schedule sequential), then IQL on its frozen rewards, each divided by its segment's length (the units of
# P-IQL's summed rewards). The reward model is small for CPU runs (PT's D4RL command: embed_dim 256, 1 layer,
# 4 heads); iql_batch_size 256 as piql.yml.
default: &default
  n_timesteps: 10000
  policy: MlpPolicy
  pref_data: auto
  learning_rate: 0.0003
  batch_size: 32
  iql_batch_size: 256
  reward_steps: 2000
  reward_schedule: sequential
  reward_normalization: length
  expectile: 0.7
  beta: 0.3333
  reward_kwargs: {embed_dim: 64, n_layers: 1, n_heads: 4, attn_dim: 64, dropout: 0.1}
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
  reward_steps: 800
  reward_kwargs: {embed_dim: 16, n_heads: 2, attn_dim: 8, dropout: 0.1, learning_rate: 0.001}
  policy_kwargs: "dict(net_arch=[64, 64])"
