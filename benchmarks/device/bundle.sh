#!/usr/bin/env bash
# Download, on this machine (which reaches PyPI), the wheels that the GPU machine lacks and cannot fetch (it reaches
# no registry): the package's simulator and RL stack at the versions installed here, so that data generated there
# equals the data generated here. About 47 MB; the device tool carries at most 64 MiB with the working tree.
#
#   bash benchmarks/device/bundle.sh            # -> .device_wheels/ (git-ignored; name it in the run's `carry`)
#   PYTHON_VERSION=3.12 bash benchmarks/device/bundle.sh   # the device image's Python (3.12 when last seen)
set -euo pipefail
cd "$(dirname "$0")/../.."
out=.device_wheels
py=${PYTHON_VERSION:-3.12}
# what the GPU image lacks (it has torch, numpy, scipy, imageio, cloudpickle, absl-py, etils, tqdm, rich, pyyaml)
pkgs=(stable-baselines3 sb3-contrib gymnasium farama-notifications mujoco metaworld glfw PyOpenGL)
specs=()
for p in "${pkgs[@]}"; do
  v=$(python -c "import importlib.metadata as m; print(m.version('$p'))")
  specs+=("$p==$v")
done
rm -rf "$out.tmp" && mkdir -p "$out.tmp"
python -m pip download -q --no-deps --only-binary=:all: --python-version "$py" \
  --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 --platform manylinux_2_28_x86_64 --platform any \
  -d "$out.tmp" "${specs[@]}"
rm -rf "$out" && mv "$out.tmp" "$out"   # a failed download leaves the previous bundle in place
printf '%s\n' "${specs[@]}" > "$out/requirements.txt"
du -sh "$out"
ls "$out"
