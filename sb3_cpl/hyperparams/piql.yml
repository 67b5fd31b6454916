# rl-zoo3 hyperparameters of P-IQL (reward model and IQL): python train.py --algo piql --env <id>.
# n_timesteps counts gradient steps; IQL runs in every step, the reward model in the first reward_steps of them too
# (P-IQL's default without reward_steps: the first 10%, reward_fraction; paper: 50k of 500k). iql_batch_size 256 keeps
# these CPU-sized runs short; P-IQL's default (None) is every transition of a pair batch's segments, as the paper's code.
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

# Image observations (sb3_cpl.envs.image), CPU-sized like cpl.yml's image entries (the tiny image datasets).
bin-picking-image-v3: &image
  <<: *default
  n_timesteps: 200
  policy: CnnPolicy
  batch_size: 8
  iql_batch_size: 64
  reward_steps: 50
  policy_kwargs: "dict(net_arch=[256, 256], dropout=0.5, features_extractor_kwargs=dict(pad=4))"
  pref_data: bin-picking-image-tiny

bin-picking-image-v2:
  <<: *image
  pref_data: bin-picking-image-tiny

button-press-image-v3:
  <<: *image
  pref_data: button-press-image-tiny

button-press-image-v2:
  <<: *image
  pref_data: button-press-image-tiny

door-open-image-v3:
  <<: *image
  pref_data: door-open-image-tiny

door-open-image-v2:
  <<: *image
  pref_data: door-open-image-tiny

drawer-open-image-v3:
  <<: *image
  pref_data: drawer-open-image-tiny

drawer-open-image-v2:
  <<: *image
  pref_data: drawer-open-image-tiny

plate-slide-image-v3:
  <<: *image
  pref_data: plate-slide-image-tiny

plate-slide-image-v2:
  <<: *image
  pref_data: plate-slide-image-tiny

sweep-into-image-v3:
  <<: *image
  pref_data: sweep-into-image-tiny

sweep-into-image-v2:
  <<: *image
  pref_data: sweep-into-image-tiny

PointGoalImage-v0:
  <<: *default
  n_timesteps: 1000
  policy: CnnPolicy
  pref_data: toy-image
  reward_steps: 300
  policy_kwargs: "dict(net_arch=[64, 64], features_extractor_kwargs=dict(features_dim=32, n_filters=16, n_layers=2, pad=1))"
