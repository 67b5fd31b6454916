#!/usr/bin/env bash
# On the GPU machine (sourced by the device scripts): install the carried wheels offline, put the checkout on the
# path (no build: the machine reaches no registry for setuptools), check the imports, print the machine.
set -euo pipefail
if [ "${SKIP_INSTALL:-0}" = 1 ]; then
  echo "SKIP_INSTALL=1: using the packages installed here"
elif [ ! -f .device_wheels/requirements.txt ]; then
  echo "no .device_wheels/ here: run 'bash benchmarks/device/bundle.sh' on the dev machine and carry .device_wheels" >&2
  exit 2
else
  # into a folder of the checkout, not the image's venv (whose files may be read-only); without pip there,
  # a wheel is a zip file that unpacks onto the path
  rm -rf .device_pkgs
  python -m pip install -q --no-index --no-deps --target .device_pkgs .device_wheels/*.whl 2>/dev/null ||
    python -c "import sys, zipfile; [zipfile.ZipFile(w).extractall('.device_pkgs') for w in sys.argv[1:]]" .device_wheels/*.whl
  export PYTHONPATH="$PWD/.device_pkgs"
fi
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" MUJOCO_GL="${MUJOCO_GL:-egl}"
python - <<'PY'
import importlib.metadata as m, torch, sb3_cpl, metaworld, mujoco  # noqa: F401
import os
req = ".device_wheels/requirements.txt"
want = dict(ln.strip().split("==") for ln in open(req) if ln.strip()) if os.path.exists(req) else {}
got = {k: m.version(k) for k in want}
assert os.environ.get("SKIP_INSTALL") == "1" or got == want, f"installed {got}, bundled {want}"
print("device:", torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no CUDA", "| torch", torch.__version__, "|", got)
PY
