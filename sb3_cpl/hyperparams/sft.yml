# rl-zoo3 hyperparameters of SFT (BC on the preferred segments), one entry per env id.
PointGoal-v0:
  n_timesteps: 3000
  policy: MlpPolicy
  pref_data: toy
  learning_rate: 0.001
  batch_size: 32
  policy_kwargs: "dict(net_arch=[64, 64])"
