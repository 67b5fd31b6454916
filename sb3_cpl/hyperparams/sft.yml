# rl-zoo3 hyperparameters of sft: python train.py --algo sft --env <id>.
# Sized for about 15 minutes on 2 CPU cores, dataset generation included.
# n_timesteps counts gradient steps. pref_data: a .npz path or a dataset name (sb3_cpl.data.named):
# "<task>-dense" / "<task>-sparse" are the paper-style presets (regret teacher, seed 0), cached on first use;
# "auto" is "<env id>:dense". The -v2 ids are the paper's names; they build the v3 tasks.
default: &default
  n_timesteps: 10000
  policy: MlpPolicy
  pref_data: auto
  learning_rate: 0.0003
  batch_size: 32
  bc_data: preferred
  mode: auto
  policy_kwargs: "dict(net_arch=[256, 256])"

bin-picking-v3:
  <<: *default
  pref_data: bin-picking-dense

bin-picking-v2:
  <<: *default
  pref_data: bin-picking-dense

button-press-v3: &button-press  # tuned: benchmark.md section 17 (the button-press study's best trial, 3 seeds)
  <<: *default
  pref_data: button-press-dense
  learning_rate: 0.0022465104750516644
  batch_size: 16
  bc_steps: 3787
  ema_decay: 0.999

button-press-v2:
  <<: *button-press

door-open-v3:
  <<: *default
  pref_data: door-open-dense

door-open-v2:
  <<: *default
  pref_data: door-open-dense

drawer-open-v3: &drawer-open  # tuned: benchmark.md section 17 (the drawer-open study's best trial, 3 seeds)
  <<: *default
  pref_data: drawer-open-dense
  learning_rate: 0.002876974032693554
  bc_steps: 428
  ema_decay: 0.0

drawer-open-v2:
  <<: *drawer-open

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
  n_timesteps: 3000
  pref_data: toy
  learning_rate: 0.001
  mode: comparison
  policy_kwargs: "dict(net_arch=[64, 64])"

# Image observations (sb3_cpl.envs.image), CPU-sized like cpl.yml's image entries (the tiny image datasets).
bin-picking-image-v3: &image
  <<: *default
  n_timesteps: 200
  policy: CnnPolicy
  batch_size: 8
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
  learning_rate: 0.001
  batch_size: 16
  policy_kwargs: "dict(net_arch=[64, 64], features_extractor_kwargs=dict(features_dim=32, n_filters=16, n_layers=2, pad=1))"
