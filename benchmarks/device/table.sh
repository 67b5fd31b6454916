#!/usr/bin/env bash
# The six-task table's GPU-heavy columns ([fair]: P-IQL and PT seeds) in one call of the device tool, <= 10 min:
#
#   bash benchmarks/device/bundle.sh        # here, once (the wheels the GPU machine cannot download)
#   device run, carry [".device_wheels"], timeout_s 600:
#     bash benchmarks/device/table.sh
#   then here: tar -xzf <files_at>/table.tar.gz -C benchmarks/results/   (into dense_v2_hard/, resumable)
#
# It installs the wheels, generates the six hard datasets with every core (the same seeded data as here: same
# library versions; benchmarks/data_check.py compares their summaries with the recorded ones), runs the planned
# runs on --workers processes sharing the GPU (--device cuda; precision auto = bf16 there), stops launching at
# BUDGET_S, and packs the finished runs' JSON and logs into $OUT/table.tar.gz. Rerunning skips finished runs.
# Environment: PLAN (v2; algos for IPL/PPL), METHODS (piql,pt), SEEDS (1,2,3,4), TASKS (all six), WORKERS (12), BUDGET_S (500), DEVICE (cuda),
# EXTRA (more compare.py arguments), SKIP_INSTALL=1 to use the packages installed (a CPU trial of the script).
set -uo pipefail
cd "$(dirname "$0")/../.."
start=$(date +%s)
source benchmarks/device/setup.sh || exit $?
out=${OUT:-/tmp/device_out}
mkdir -p "$out" .device_data .device_results
export SB3_CPL_CACHE="$PWD/.device_data/cache"
res=.device_results/dense_v2_hard
tasks=${TASKS:-bin-picking,button-press,door-open,drawer-open,plate-slide,sweep-into}
workers=${WORKERS:-12}
nproc_=$(nproc)
# the data: one task at a time, every core on its episodes and regret rollouts
python - "$tasks" "$nproc_" <<'PY' || exit 3
import sys, time
from pathlib import Path
sys.path.insert(0, "benchmarks")
from dense_table import ensure_dataset
for task in sys.argv[1].split(","):
    t = time.time()
    ensure_dataset(Path(".device_data"), task, int(sys.argv[2]), "hard")
    print(f"data {task}: {time.time() - t:.0f} s", flush=True)
PY
python benchmarks/data_check.py --data-dir .device_data --preset hard --out "$out/data_check.json"
left=$(( ${BUDGET_S:-500} - ($(date +%s) - start) ))
echo "runs: ${left} s left of BUDGET_S"
if [ "$left" -gt 60 ]; then
  set -m  # the sweep in its own process group: stopping it stops its compare.py runs too
  python benchmarks/dense_table.py run --plan "${PLAN:-v2}" --data hard \
    --methods "${METHODS:-piql,pt}" --seeds "${SEEDS:-1,2,3,4}" --tasks "$tasks" --workers "$workers" \
    --data-dir .device_data --results "$res" --extra "--device ${DEVICE:-cuda} ${EXTRA:-}" &
  pid=$!
  end=$((SECONDS + left))
  while kill -0 "$pid" 2>/dev/null && [ "$SECONDS" -lt "$end" ]; do sleep 2; done
  kill -TERM -- "-$pid" 2>/dev/null && echo "BUDGET_S reached: unfinished runs stopped (rerun to resume)"
  wait "$pid"
  set +m
fi
# finished runs only (a run writes its JSON when it ends) with their logs; per-run folders (evaluations.npz) stay
(cd .device_results && for j in $(find . -name '*_s*.json'); do echo "$j"; [ -f "${j%.json}.log" ] && echo "${j%.json}.log"; done \
  | tar -czf "$out/table.tar.gz" -T -)
echo "packed $(cd .device_results && find . -name '*_s*.json' | wc -l) finished runs into $out/table.tar.gz"
