# The CPL paper's configuration (Meta-World, state): MLP 512x512, dropout 0.25, batch 96, lr 1e-4,
# 200k BC steps then CPL with a 10k warm-up, 500k steps in all. For a GPU machine:
#   python train.py --algo cpl --env drawer-open-v2 --conf-file cpl_gpu --eval-freq 5000 --eval-episodes 25
default: &default
  n_timesteps: 500000
  policy: MlpPolicy
  pref_data: auto
  learning_rate: 0.0001
  batch_size: 96
  alpha: 0.1
  contrastive_bias: 0.5
  bc_steps: 200000
  lr_warmup_steps: 10000
  mode: auto
  policy_kwargs: "dict(net_arch=[512, 512], dropout=0.25)"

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

# Image observations, the paper's configuration: 64x64 RGB from corner2 (fov 20 at (1.5, -0.35, 1.1), goal hidden),
# DrQ-v2 encoder with random shifts (pad 4), dropout 0.5 on the actor, batch 64 segments in score mode (all 2,016
# pairs among them), 40k BC steps then CPL, 120k steps in all, evaluation every 2,500 steps. On a GPU machine:
#   MUJOCO_GL=egl python train.py --algo cpl --env drawer-open-image-v2 --conf-file cpl_gpu --device cuda --eval-freq 2500
# The first run renders the "<task>-image-dense" dataset (2,500 segments of 64 steps: ~125k frames) and caches it.
bin-picking-image-v3: &image
  <<: *default
  n_timesteps: 120000
  policy: CnnPolicy
  batch_size: 64
  bc_steps: 40000
  mode: score
  policy_kwargs: "dict(net_arch=[512, 512], dropout=0.5, features_extractor_kwargs=dict(features_dim=50, pad=4))"
  pref_data: bin-picking-image-dense

bin-picking-image-v2:
  <<: *image
  pref_data: bin-picking-image-dense

button-press-image-v3:
  <<: *image
  pref_data: button-press-image-dense

button-press-image-v2:
  <<: *image
  pref_data: button-press-image-dense

door-open-image-v3:
  <<: *image
  pref_data: door-open-image-dense

door-open-image-v2:
  <<: *image
  pref_data: door-open-image-dense

drawer-open-image-v3:
  <<: *image
  pref_data: drawer-open-image-dense

drawer-open-image-v2:
  <<: *image
  pref_data: drawer-open-image-dense

plate-slide-image-v3:
  <<: *image
  pref_data: plate-slide-image-dense

plate-slide-image-v2:
  <<: *image
  pref_data: plate-slide-image-dense

sweep-into-image-v3:
  <<: *image
  pref_data: sweep-into-image-dense

sweep-into-image-v2:
  <<: *image
  pref_data: sweep-into-image-dense
