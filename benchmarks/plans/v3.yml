# The table v3, pre-registered: written and committed before its first run. `benchmarks/dense_table.py run --plan v3`
# runs exactly what this file lists (an unplanned method, task or seed is refused, and so is a run from a tree with
# uncommitted changes); each result file records this file's digest, so the report says when the plan changed after
# a run. Changing this file after runs exist is allowed only with a note under `changes:` saying what and why.
name: v3
results: benchmarks/results/dense_v3

# Data: the `hard` preset (half a perturbed expert, half a behaviour with a systematic error; regret teacher), one
# dataset per task AND seed: the run with seed s trains on the dataset generated with seed s, so a seed varies the
# data and the training together.
data:
  preset: hard
  teacher: regret
  generation_seed: run seed

# Budget and evaluation, the same for every run of the table (passed to benchmarks/compare.py as given here)
budget:
  gradient_steps: 30000
  eval_every: 2000
  eval_episodes: 25   # episode i of every evaluation reset with seed 10,000 + i (the same episodes for every method)
  final: mean success of the last 3 evaluations
  flattened: slope of a least-squares line through the last third of the evaluations, in success points per 10k steps
compare_args: --steps 30000 --eval-freq 2000 --eval-episodes 25 --precision fp32 --threads 1

groups:
  # the main columns, 5 seeds on the six tasks
  - methods: [cpl, cpl_zoo, sft, fbc, sft_bcpre]
    tasks: [bin-picking, button-press, door-open, drawer-open, plate-slide, sweep-into]
    seeds: [0, 1, 2, 3, 4]
  # filtered BC's fraction: 0.1 and 0.5 beside the pre-registered 0.2, on the two tasks where CPL trailed BC on the
  # best 20% most in the table v2
  - methods: [fbc10, fbc50]
    tasks: [drawer-open, sweep-into]
    seeds: [0, 1, 2, 3, 4]
  # the costly baselines at the v3 budget on those two tasks (their other cells stay the table v2's, at 6,000 steps)
  - methods: [piql, ipl]
    tasks: [drawer-open, sweep-into]
    seeds: [0, 1, 2]

# What the table is for: per task, which method a user should pick at this budget
headline:
  reference: cpl_zoo          # CPL as the package ships it (train.py's settings)
  compare_with: [cpl, sft, fbc, sft_bcpre, piql, ipl]
  test: paired t-test over the seeds both methods have (same seed = same data and evaluation episodes), two-sided
  correction: Holm over every test of the table (all pairs of headline methods on every task), at 5% family-wise
  win: the reference's mean final success is higher and the Holm-adjusted p-value is below 0.05
  loss: lower, Holm-adjusted p below 0.05
  otherwise: no detectable difference at 5 seeds
  pick: per task, the method with the highest mean final success; where it is not significantly above the next, the
    cheaper of the two (filtered BC and SFT cost less than CPL per step)

# changes after the first run (none so far)
changes: []
