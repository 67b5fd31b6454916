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
