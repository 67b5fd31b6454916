# rl-zoo3 hyperparameters of cpl: python train.py --algo cpl --env <id>.
# Sized for about 15 minutes on 2 CPU cores, dataset generation included (the paper's scale: cpl_gpu.yml).
# n_timesteps counts gradient steps. pref_data: a .npz path or a dataset name (sb3_cpl.data.named):
# "<task>-dense" / "<task>-sparse" are the paper-style presets (regret teacher, seed 0), cached on first use;
# "auto" is "<env id>:dense". The -v2 ids are the paper's names; they build the v3 tasks.
default: &default
  n_timesteps: 10000
  policy: MlpPolicy
  pref_data: auto  # the env's dense dataset, generated and cached on first use
  learning_rate: 0.0003
  batch_size: 32
  alpha: 0.1
  contrastive_bias: 0.5
  bc_steps: 2000  # BC on all segments first (20% of the run), then CPL with a fresh optimizer: benchmark.md, [defaults]
  lr_warmup_steps: 500
  ema_decay: 0.99  # act, evaluate and save with the average of the last ~100 steps' weights: benchmark.md, [defaults]
  mode: auto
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

door-open-v3: &door-open  # tuned: benchmark.md section 17 (the door-open study's best trial + the default's EMA, 3 seeds)
  <<: *default
  pref_data: door-open-dense
  alpha: 0.12520653814999466
  contrastive_bias: 0.7863920247793146
  learning_rate: 0.0004815573400076282
  batch_size: 96
  bc_steps: 2724

door-open-v2:
  <<: *door-open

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
  n_timesteps: 3000
  bc_steps: 0  # the toy's measured setting (benchmark.md section 5)
  ema_decay: 0.0
  pref_data: toy
  learning_rate: 0.001
  mode: comparison
  policy_kwargs: "dict(net_arch=[64, 64])"

# Image observations (64x64 RGB from the paper's camera, sb3_cpl.envs.image), sized to check the pipeline on a CPU:
# the "<task>-image-tiny" datasets (32 segments of 16 steps, <= 544 frames rendered once, ~2 minutes with
# MUJOCO_GL=osmesa), a DrQ-v2 encoder with random shifts, dropout 0.5 on the actor, dense data in score mode.
# Evaluation renders every step (3-11 frames/s on a CPU with osmesa), so keep it short:
#   MUJOCO_GL=osmesa python train.py --algo cpl --env drawer-open-image-v2 -n 50 --eval-freq 50 --eval-episodes 1
# The paper's scale (120k steps, 40k BC, batch 64, the 2.5K dense image data) is in cpl_gpu.yml.
bin-picking-image-v3: &image
  <<: *default
  n_timesteps: 200
  policy: CnnPolicy
  batch_size: 8
  bc_steps: 20
  ema_decay: 0.0  # a pipeline check of a few hundred steps
  lr_warmup_steps: 10
  mode: score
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

# The toy task seen through 16x16 pictures (no OpenGL needed): CnnPolicy end to end in about a minute on a CPU.
PointGoalImage-v0:
  <<: *default
  n_timesteps: 600
  bc_steps: 0
  ema_decay: 0.0
  policy: CnnPolicy
  pref_data: toy-image
  learning_rate: 0.001
  batch_size: 16
  mode: score
  policy_kwargs: "dict(net_arch=[64, 64], features_extractor_kwargs=dict(features_dim=32, n_filters=16, n_layers=2, pad=1))"
