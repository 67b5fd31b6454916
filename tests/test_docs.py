"""The documentation's algorithm pages: every Python example runs as written, and each "Can I use?" table's
policies are the ones the class offers."""

import re
from pathlib import Path

import pytest

import sb3_cpl

DOCS = Path(__file__).resolve().parent.parent / "docs"
PAGES = sorted((DOCS / "algorithms").glob("*.md"))
CLASSES = {"cpl": "CPL", "sft": "SFT", "filtered_bc": "SFT", "piql": "PIQL", "pt": "PT", "ppo_rlhf": "PPORLHF"}
CLASSES |= {"ppl": "PPL", "ipl": "IPL"}


def test_every_algorithm_has_a_page():
    assert {p.stem for p in PAGES} == set(CLASSES)


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.stem)
def test_the_page_s_examples_run(page, tmp_path, monkeypatch):
    blocks = re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)
    assert blocks, f"{page.name}: no example"
    monkeypatch.chdir(tmp_path)
    for code in blocks:
        code = code.replace('"/tmp/', f'"{tmp_path}/')
        namespace: dict = {}
        exec(compile(code, str(page), "exec"), namespace)
        assert namespace["loaded"].predict(namespace["env"].reset(seed=1)[0], deterministic=True)[0] is not None


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.stem)
def test_the_can_i_use_table_names_the_class_s_policies(page):
    text = page.read_text()
    cls = getattr(sb3_cpl, CLASSES[page.stem])
    for alias in ("MlpPolicy", "CnnPolicy", "MultiInputPolicy"):
        claimed = re.search(rf"\(`{alias}`\) \| ✔", text) is not None
        assert claimed == (alias in cls.policy_aliases), (page.name, alias)
    assert f".. autoclass:: sb3_cpl.{CLASSES[page.stem]}" in text
