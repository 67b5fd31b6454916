#!/usr/bin/env bash
# Install a built wheel into a clean virtual environment and run the README's quickstart from it (outside the
# checkout, so the installed package is the one imported).
set -euo pipefail
wheel="$(realpath "$1")"
python - "$wheel" <<'PY'
import sys, zipfile
names = set(zipfile.ZipFile(sys.argv[1]).namelist())
need = ["sb3_cpl/py.typed", "sb3_cpl/label/static/index.html", "sb3_cpl/label/static/app.js", "sb3_cpl/label/static/admin.html", "sb3_cpl/label/static/rate.html"]
need += [f"sb3_cpl/hyperparams/{algo}.yml" for algo in ("cpl", "sft", "piql", "pt", "ppo_rlhf", "ppl", "ipl")]
missing = [n for n in need if n not in names]
if missing:
    sys.exit(f"wheel check: {sys.argv[1]} lacks {missing}")
print(f"wheel check: {len(names)} files, the yml files, the label page and py.typed among them")
PY
venv="$(mktemp -d)/venv"
python -m venv "$venv"
"$venv/bin/python" -m pip install -q torch==2.13.0 "$wheel"
work="$(mktemp -d)"
# the quickstart block of the README, as written
python - "$work/quickstart.py" <<'PY'
import re, sys
text = open("README.md").read()
block = re.search(r"## Quickstart.*?```python\n(.*?)```", text, flags=re.S).group(1)
open(sys.argv[1], "w").write(block)
PY
(cd "$work" && "$venv/bin/python" quickstart.py && "$venv/bin/python" -c "
import sb3_cpl, pathlib
root = pathlib.Path(sb3_cpl.__file__).parent
assert 'site-packages' in str(root), root
assert (root / 'hyperparams' / 'cpl.yml').is_file() and (root / 'py.typed').is_file()
print('wheel check: quickstart ran from', root)")
