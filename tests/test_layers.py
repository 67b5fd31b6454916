"""The package's structure: imports run one way (downwards through the layers), with no cycle, lazy imports included,
and no module only re-exports another."""

import ast
from collections import defaultdict
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "sb3_cpl"
#: bottom to top; a module may import its own layer and the layers below it (imports inside functions count)
LAYERS = [
    ("sb3_cpl.version", "sb3_cpl.distributions"),
    ("sb3_cpl.envs",),
    ("sb3_cpl.data",),
    ("sb3_cpl.io",),
    ("sb3_cpl.common",),
    ("sb3_cpl.reward",),
    ("sb3_cpl.cpl", "sb3_cpl.sft", "sb3_cpl.piql", "sb3_cpl.pt", "sb3_cpl.ppl", "sb3_cpl.ipl", "sb3_cpl.rlhf"),
    ("sb3_cpl.label", "sb3_cpl.loop", "sb3_cpl.zoo", "sb3_cpl.cli"),
]


def layer(module: str) -> int | None:
    for i, prefixes in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return i
    return None


def modules() -> dict[str, Path]:
    out = {}
    for path in PKG.rglob("*.py"):
        name = ".".join(path.relative_to(PKG.parent).with_suffix("").parts)
        out[name.removesuffix(".__init__")] = path
    return out


def imports(path: Path, mods: dict[str, Path]) -> list[tuple[str, int]]:
    """The package modules ``path`` imports (anywhere in it), resolved to the deepest existing module."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("sb3_cpl"):
            targets = [f"{node.module}.{a.name}" for a in node.names] + [node.module]
        elif isinstance(node, ast.Import):
            targets = [a.name for a in node.names if a.name.startswith("sb3_cpl")]
        else:
            continue
        for t in targets:
            while t and t not in mods:
                t = t.rpartition(".")[0]
            if t:
                found.append((t, node.lineno))
                break
    return found


def test_every_module_is_in_a_layer_and_imports_only_downwards():
    mods = modules()
    unplaced = sorted(m for m in mods if m != "sb3_cpl" and layer(m) is None)
    assert not unplaced, f"modules in no layer (add them to LAYERS): {unplaced}"
    upward = []
    for name, path in mods.items():
        me = layer(name)
        for target, line in imports(path, mods):
            if me is not None and (to := layer(target)) is not None and to > me:
                upward.append(f"{path.relative_to(PKG.parent)}:{line} imports {target} (layer {to} > {me})")
    assert not upward, "\n".join(upward)


def test_no_import_cycle_among_modules():
    mods = modules()
    graph = defaultdict(set)
    for name, path in mods.items():
        for target, _ in imports(path, mods):
            if target != name and mods[target].name != "__init__.py":
                graph[name].add(target)
    # Tarjan's strongly connected components
    index, low, stack, on, cycles, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while (w := stack.pop()) != v:
                on.discard(w)
                comp.append(w)
            on.discard(v)
            if comp:
                cycles.append(sorted([v, *comp]))

    for v in list(mods):
        if v not in index:
            visit(v)
    assert not cycles, cycles


def test_no_module_only_re_exports_another():
    """A module whose body is imports, ``__all__`` and a docstring is an alias left behind by a move (packages'
    ``__init__`` files, which gather their folder's public names, excepted)."""
    aliases = []
    for name, path in modules().items():
        if path.name == "__init__.py":
            continue
        body = ast.parse(path.read_text()).body
        kinds = {type(node) for node in body if not (isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant))}
        if (
            kinds
            and kinds <= {ast.Import, ast.ImportFrom, ast.Assign}
            and all(
                not isinstance(n, ast.Assign) or [t.id for t in n.targets if isinstance(t, ast.Name)] == ["__all__"]
                for n in body
                if isinstance(n, ast.Assign)
            )
        ):
            aliases.append(name)
    assert not aliases, aliases


def test_benchmark_scripts_never_import_the_tests():
    """The evidence does not depend on the test suite (helpers both need live in benchmarks/ or the package)."""
    offenders = []
    for path in (PKG.parent / "benchmarks").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            if any(n == "tests" or n.startswith(("tests.", "test_", "conftest")) for n in names):
                offenders.append(f"{path.relative_to(PKG.parent)}:{node.lineno}")
        if '"tests"' in path.read_text() and "sys.path" in path.read_text():
            offenders.append(f"{path.relative_to(PKG.parent)}: puts tests/ on sys.path")
    assert not offenders, offenders


#: the package files one CPL gradient step runs code of (docs/guides/layout.md: "Reading one CPL gradient step")
STEP_FILES = {"cpl/cpl.py", "common/step.py", "common/policies.py", "common/losses.py"}
#: the offline base class's two accessors a step reads (attribute-like properties: the precision flag, the metrics)
STEP_ACCESSORS = {("common/offline.py", "_bf16"), ("common/offline.py", "device_metrics")}


def _traced_step(model) -> set[tuple[str, str]]:
    """(package file, function) of every package frame that runs in one ``model.train_step()``."""
    import sys

    seen: set[tuple[str, str]] = set()
    root = str(PKG) + "/"

    def tracer(frame, event, arg):
        if frame.f_code.co_filename.startswith(root):
            seen.add((frame.f_code.co_filename[len(root) :], frame.f_code.co_name))
        return None

    sys.settrace(tracer)
    try:
        model.train_step()
    finally:
        sys.settrace(None)
    return seen


@pytest.mark.filterwarnings("ignore:CPL. bc_steps")
def test_one_cpl_gradient_step_runs_code_of_four_package_files():
    """Both phases of a CPL step (BC pretraining, then the contrastive loss) run code of the four files the layout
    guide names, plus only the base class's two accessors; a step that starts calling into another module fails."""
    from sb3_cpl import CPL
    from sb3_cpl.data.toy import make_point_dataset

    data = make_point_dataset(n_episodes=10, seed=0)
    model = CPL("MlpPolicy", "PointGoal-v0", data, batch_size=4, bc_steps=2, policy_kwargs={"net_arch": [8]}, seed=0)
    model.learn(1, log_interval=None)  # the setup (samplers, metrics) and one BC step
    phases = []
    for _ in range(3):  # a BC step, the step that ends BC, a CPL step
        phases.append(model._bc_done)
        seen = _traced_step(model)
        model.num_timesteps += 1
        files = {f for f, _ in seen} - {f for f, _ in STEP_ACCESSORS}
        assert files == STEP_FILES, sorted(seen)
        assert {s for s in seen if s[0] == "common/offline.py"} <= STEP_ACCESSORS, sorted(seen)
    assert phases == [False, False, True] and model._bc_done
