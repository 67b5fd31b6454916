"""``python -m benchmarks``: every section listed with its commands, each command a script that exists."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _run(*args):
    return subprocess.run([sys.executable, "-m", "benchmarks", *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_list_names_every_section_and_its_scripts_exist():
    sys.path.insert(0, str(ROOT))
    try:
        from benchmarks.__main__ import SECTIONS
    finally:
        sys.path.remove(str(ROOT))
    out = _run("--list")
    assert out.returncode == 0, out.stderr
    for name, section in SECTIONS.items():
        assert sum(line.startswith(f"{name}: ") for line in out.stdout.splitlines()) == 1
        for line in [*section.report, *section.run, *section.quick]:
            assert (ROOT / "benchmarks" / line.split()[0]).is_file(), line
    assert {"table", "data", "speed", "labeling", "loop", "gpu"} <= set(SECTIONS)


def test_a_section_prints_its_commands_and_a_missing_mode_is_refused():
    out = _run("table", "--run", "--dry-run", "--data-dir", "/somewhere")
    assert out.returncode == 0 and "$ python benchmarks/dense_table.py run --plan v3 --workers 2 --data-dir /somewhere" in (
        out.stdout.replace(str(ROOT) + "/", "")
    )
    bad = _run("loop", "--quick")
    assert bad.returncode == 2 and "no quick command" in bad.stderr


def test_the_table_s_quick_section_runs():
    out = _run("table", "--quick")
    assert out.returncode == 0, out.stderr
    assert "**Table v3: final success**" in out.stdout and "182 runs in" in out.stdout
