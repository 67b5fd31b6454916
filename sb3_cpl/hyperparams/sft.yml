# rl-zoo3 hyperparameters of sft: python train.py --algo sft --env <id>.
# Sized for about 15 minutes on 2 CPU cores, dataset generation included (the paper's scale: sft_gpu.yml).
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
  n_timesteps: 3000
  pref_data: toy
  learning_rate: 0.001
  mode: comparison
  policy_kwargs: "dict(net_arch=[64, 64])"
