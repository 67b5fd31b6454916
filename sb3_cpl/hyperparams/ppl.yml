# rl-zoo3 hyperparameters of ppl (Policy-labeled Preference Learning): python train.py --algo ppl --env <id>.
# PPL's default form (the class's `form="clipped"`, benchmark.md's PPL-CG): a Gaussian actor clipped to the action box,
# lambda 0.5, alpha 0.02, BC on all segments for the first 40% of the steps, then PPL's loss (kl_coef 1, gamma 0.99).
# The paper's form as we read it (tanh-Gaussian, lambda 1, no BC: 0% on all 30 Meta-World runs of the table) is
# `-params form:"'paper'" contrastive_bias:1.0 bc_steps:0 policy_kwargs:"dict(net_arch=[256, 256], distribution='gaussian')"`.
# The data must hold behaviour_log_prob: the "<task>-dense" datasets of GENERATOR_VERSION >= 3 do (older
# cached files: `sb3-cpl estimate-behaviour-logp`, or estimate_behaviour: true for a BC estimate at start-up).
default: &default
  n_timesteps: 10000
  policy: MlpPolicy
  pref_data: auto  # the env's dense dataset, generated and cached on first use
  learning_rate: 0.0003
  batch_size: 32
  alpha: 0.02
  gamma: 0.99
  kl_coef: 1.0
  contrastive_bias: 0.5
  bc_steps: 4000  # 40% of n_timesteps
  lr_warmup_steps: 500  # after BC pretraining
  mode: auto
  estimate_behaviour: false
  policy_kwargs: "dict(net_arch=[256, 256], distribution='clipped_gaussian')"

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
  n_timesteps: 1000
  pref_data: toy
  contrastive_bias: 1.0  # the toy's measured setting: the paper's form (tanh-Gaussian, lambda 1, no BC)
  bc_steps: 0
  learning_rate: 0.001
  mode: comparison
  policy_kwargs: "dict(net_arch=[64, 64], distribution='gaussian')"
