# rl-zoo3 hyperparameters of CPL, one entry per env id (python train.py --algo cpl --env <id>).
# n_timesteps counts gradient steps. pref_data: a .npz path or a dataset name (see sb3_cpl.data.named).
PointGoal-v0:
  n_timesteps: 3000
  policy: MlpPolicy
  pref_data: toy
  learning_rate: 0.001
  batch_size: 32
  alpha: 0.1
  contrastive_bias: 0.5
  policy_kwargs: "dict(net_arch=[64, 64])"
