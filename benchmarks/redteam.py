"""Red team: bad inputs a hostile or careless user would try, beyond the list of the [robust2] issue.

Each case must end in a clear error: an exception of an expected kind whose message names the argument, field
or file (the case's pattern). Counted as

- *clear*: the expected kind of error, its message matches the pattern;
- *silent*: accepted without an error;
- *crash*: another exception (KeyError, IndexError, a raw numpy/torch error, ...) or an unhelpful message.

Run from the repository root (tiny data and networks; about a minute on one core)::

    PYTHONPATH=$PWD python benchmarks/redteam.py [-v]
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import sys
import tempfile
import traceback
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import yaml

CLEAR_KINDS: tuple[type[BaseException], ...] = (ValueError, TypeError, FileNotFoundError, IsADirectoryError)


class Case:
    def __init__(self, group: str, name: str, fn: Callable[[], Any], pattern: str) -> None:
        self.group, self.name, self.fn, self.pattern = group, name, fn, pattern


CASES: list[Case] = []


def case(group: str, name: str, pattern: str) -> Callable[[Callable[[], Any]], Callable[[], Any]]:
    def register(fn: Callable[[], Any]) -> Callable[[], Any]:
        CASES.append(Case(group, name, fn, pattern))
        return fn

    return register


TMP = Path(tempfile.mkdtemp(prefix="sb3cpl-redteam-"))
TINY = dict(batch_size=4, policy_kwargs=dict(net_arch=[8]), seed=0)


def _data():
    from sb3_cpl.data.toy import make_point_dataset

    return make_point_dataset(n_episodes=6, n_pairs=30, seed=0)


DATA = None


def data():
    global DATA
    if DATA is None:
        DATA = _data()
    return DATA


def arrays(**changes: Any) -> dict[str, Any]:
    rng = np.random.default_rng(0)
    a: dict[str, Any] = dict(
        obs=rng.standard_normal((6, 3, 4)).astype(np.float32),
        action=rng.uniform(-1, 1, (6, 3, 2)).astype(np.float32),
        pairs=np.array([[0, 1], [2, 3], [4, 5]]),
        label=np.array([1.0, 0.0, 0.5], np.float32),
    )
    a.update(changes)
    return {k: v for k, v in a.items() if v is not None}


def dataset(**changes: Any) -> Any:
    from sb3_cpl import PreferenceDataset

    return PreferenceDataset(**arrays(**changes))


def savez(name: str, **arrs: Any) -> Path:
    path = TMP / name
    with open(path, "wb") as f:
        np.savez(f, **arrs)
    return path


# ---------------------------------------------------------------------- dataset arrays
for _name, _changes, _pattern in [
    ("obs 1-D", dict(obs=np.zeros(6, np.float32)), "field 'obs'.*shape"),
    ("obs strings", dict(obs=np.full((6, 3, 4), "x")), "field 'obs'"),
    ("obs complex", dict(obs=np.zeros((6, 3, 4), np.complex64)), "field 'obs'"),
    ("obs bool", dict(obs=np.zeros((6, 3, 4), bool)), "field 'obs'"),
    ("obs NaN", dict(obs=np.full((6, 3, 4), np.nan, np.float32)), "field 'obs'.*NaN"),
    ("obs with zero segments", dict(obs=np.zeros((0, 3, 4), np.float32), action=np.zeros((0, 3, 2), np.float32)), "empty"),
    ("segments of length 0", dict(obs=np.zeros((6, 0, 4), np.float32), action=np.zeros((6, 0, 2), np.float32)), "length 0"),
    ("action rows != obs rows", dict(action=np.zeros((5, 3, 2), np.float32)), "field 'action'"),
    ("action inf", dict(action=np.full((6, 3, 2), np.inf, np.float32)), "field 'action'.*inf"),
    ("discrete action < 0", dict(action=-np.ones((6, 3), np.int64)), "field 'action'.*>= 0"),
    ("pairs as floats", dict(pairs=np.array([[0.5, 1.0], [2, 3], [4, 5]])), "field 'pairs'"),
    ("pairs index -1", dict(pairs=np.array([[0, -1], [2, 3], [4, 5]])), "field 'pairs'.*indices"),
    ("pairs index == N", dict(pairs=np.array([[0, 6], [2, 3], [4, 5]])), "field 'pairs'.*indices"),
    ("pairs shape (M, 3)", dict(pairs=np.zeros((3, 3), np.int64)), "field 'pairs'.*shape"),
    ("label 1.5", dict(label=np.array([1.5, 0, 0], np.float32)), "field 'label'.*\\[0, 1\\]"),
    ("label NaN", dict(label=np.array([np.nan, 0, 0], np.float32)), "field 'label'.*NaN"),
    ("label shape (M, 1)", dict(label=np.zeros((3, 1), np.float32)), "field 'label'.*shape"),
    ("label without pairs", dict(pairs=None), "'pairs'"),
    ("score of wrong length", dict(score=np.zeros(5, np.float32)), "field 'score'"),
    ("score inf", dict(score=np.full(6, np.inf, np.float32)), "field 'score'"),
    ("mask value 2", dict(mask=np.full((6, 3), 2)), "field 'mask'"),
    ("mask row all False", dict(mask=np.array([[True] * 3] * 5 + [[False] * 3])), "field 'mask'.*no real step"),
    ("mask shape", dict(mask=np.ones((6, 2), bool)), "field 'mask'.*shape"),
    ("reward NaN", dict(reward=np.full((6, 3), np.nan, np.float32)), "field 'reward'"),
    ("next_obs shape", dict(next_obs=np.zeros((6, 5), np.float32)), "field 'next_obs'"),
    ("sim_state 1-D", dict(sim_state=np.zeros(6)), "field 'sim_state'"),
    ("sim_state inf", dict(sim_state=np.full((6, 2), np.inf)), "field 'sim_state'.*inf"),
    ("state of other length", dict(state=np.zeros((6, 2, 4), np.float32)), "field 'state'"),
    ("metadata with a set", dict(metadata={"x": {1, 2}}), "field 'metadata'.*JSON"),
    ("segments.episode of wrong length", dict(metadata={"segments": {"episode": [0, 1]}}), "segments.episode"),
]:

    def _make(changes: dict[str, Any] = _changes) -> Any:
        ds = dataset(**{k: v for k, v in changes.items() if k != "metadata"}, metadata=changes.get("metadata"))
        if "segments" in ds.metadata:
            ds.split(0.5)
        return ds

    case("dataset arrays", _name, _pattern)(_make)


# ---------------------------------------------------------------------- dataset files
def _load(path: Path) -> Any:
    from sb3_cpl import PreferenceDataset

    return PreferenceDataset.load(path)


@case("dataset files", "empty file", r"empty\.npz: not an \.npz file")
def _empty_file() -> Any:
    (TMP / "empty.npz").write_bytes(b"")
    return _load(TMP / "empty.npz")


@case("dataset files", "text file named .npz", r"text\.npz: not an \.npz file")
def _text_file() -> Any:
    (TMP / "text.npz").write_text("obs,action\n1,2\n")
    return _load(TMP / "text.npz")


@case("dataset files", "unknown field", r"unknown field 'evil'")
def _unknown_field() -> Any:
    return _load(savez("unknown.npz", **arrays(), evil=np.zeros(1)))


@case("dataset files", "object array", r"field 'obs' holds Python objects")
def _object_array() -> Any:
    path = TMP / "objects.npz"
    np.savez(path, **{**arrays(), "obs": np.array([object()] * 6)})
    return _load(path)


@case("dataset files", "metadata not JSON", r"field 'metadata': not valid JSON")
def _meta_not_json() -> Any:
    return _load(savez("meta.npz", **arrays(), metadata=np.array("{not json")))


@case("dataset files", "metadata a JSON list", r"field 'metadata': expected a JSON object")
def _meta_list() -> Any:
    return _load(savez("meta_list.npz", **arrays(), metadata=np.array("[1, 2]")))


@case("dataset files", "format_version 99", r"unknown format_version 99")
def _version() -> Any:
    return _load(savez("v99.npz", **arrays(), metadata=np.array(json.dumps({"format_version": 99}))))


@case("dataset files", "truncated file", r"corrupt or truncated|not an \.npz file")
def _truncated() -> Any:
    full = savez("full.npz", **arrays()).read_bytes()
    (TMP / "trunc.npz").write_bytes(full[: len(full) // 2])
    return _load(TMP / "trunc.npz")


@case("dataset files", "missing obs", r"required field 'obs' is missing")
def _missing_obs() -> Any:
    a = arrays()
    del a["obs"]
    return _load(savez("no_obs.npz", **a))


@case("dataset files", "header with a negative dimension", r"field 'obs' has no valid \.npy header")
def _negative_header() -> Any:
    path = TMP / "neg.npz"
    text = repr({"descr": "<f4", "fortran_order": False, "shape": (-5, 3, 4)}).encode()
    text += b" " * (64 - (10 + len(text) + 1) % 64) + b"\n"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("obs.npy", np.lib.format.magic(1, 0) + len(text).to_bytes(2, "little") + text)
    return _load(path)


@case("dataset files", "many fields that together exceed the limit", r"with the fields before it, above the limit")
def _sum_over_limit() -> Any:
    from sb3_cpl import PreferenceDataset

    path = savez("sum.npz", **arrays(obs=np.zeros((6, 3, 4), np.float32), action=np.zeros((6, 3, 2), np.float32)))
    return PreferenceDataset.load(path, max_bytes=300)


@case("dataset files", "a directory", r"is a directory")
def _directory() -> Any:
    return _load(TMP)


@case("dataset files", "a dangling symlink", r"no such preference dataset file")
def _dangling() -> Any:
    link = TMP / "dangling.npz"
    if not link.is_symlink():
        link.symlink_to(TMP / "nowhere.npz")
    return _load(link)


# ---------------------------------------------------------------------- algorithm arguments
def _cpl(**kw: Any) -> Any:
    from sb3_cpl import CPL

    return CPL("MlpPolicy", kw.pop("env", "PointGoal-v0"), kw.pop("pref_data", data()), **{**TINY, **kw})


for _name, _kw, _pattern in [
    ("alpha nan", dict(alpha=float("nan")), "alpha"),
    ("alpha inf", dict(alpha=float("inf")), "alpha"),
    ("contrastive_bias 0", dict(contrastive_bias=0.0), "contrastive_bias"),
    ("bc_steps -1", dict(bc_steps=-1), "bc_steps"),
    ("learning_rate -1", dict(learning_rate=-1.0), "learning_rate"),
    ("learning_rate nan", dict(learning_rate=float("nan")), "learning_rate"),
    ("val_fraction 1", dict(val_fraction=1.0), "val_fraction"),
    ("mode bogus", dict(mode="bogus"), "mode"),
    ("batch_size 0", dict(batch_size=0), "batch_size"),
    ("batch_size '8'", dict(batch_size="8"), "batch_size"),
    ("batch_size True", dict(batch_size=True), "batch_size"),
    ("batch_size above the pairs", dict(batch_size=10**6), "batch_size"),
    ("segment_length above the data's", dict(segment_length=10**3), "segment_length"),
    ("segment_length 0", dict(segment_length=0), "segment_length"),
    ("bc_data bogus", dict(bc_data="bogus"), "bc_data"),
    ("precision fp8", dict(precision="fp8"), "precision"),
    ("chunk_size 0", dict(chunk_size=0), "chunk_size"),
    ("kl_reference without bc_steps", dict(kl_reference=True), "kl_reference"),
    ("misspelled env id", dict(env="PointGol-v0"), "PointGoal-v0"),
    ("pref_data a missing file", dict(pref_data="missing.npz"), "missing.npz"),
    ("pref_data an int", dict(pref_data=42), "PreferenceDataset|pref_data"),
    ("pref_data unknown preset", dict(pref_data="drawer-open-v3:bogus"), "bogus"),
    ("pref_data toy:1.5", dict(pref_data="toy:1.5"), "toy:<seed>"),
    ("data for another env", dict(env="Pendulum-v1"), "field 'obs'"),
]:
    case("algorithm arguments", _name, _pattern)(lambda kw=_kw: _cpl(**kw))


@case("algorithm arguments", "actions outside the env's bounds", r"field 'action'.*outside the env's action bounds")
def _outside() -> Any:
    d = dataset(obs=np.zeros((6, 3, 4), np.float32), action=np.full((6, 3, 2), 2.0, np.float32))
    return _cpl(pref_data=d)


@case("algorithm arguments", "discrete actions for a Box env", r"field 'action'.*discrete")
def _discrete() -> Any:
    return _cpl(pref_data=dataset(action=np.zeros((6, 3), np.int64)))


@case("algorithm arguments", "PIQL gamma 1.5", r"gamma")
def _piql_gamma() -> Any:
    from sb3_cpl import PIQL

    return PIQL("MlpPolicy", "PointGoal-v0", data(), gamma=1.5, reward_steps=1)


@case("algorithm arguments", "PIQL expectile 1", r"expectile")
def _piql_expectile() -> Any:
    from sb3_cpl import PIQL

    return PIQL("MlpPolicy", "PointGoal-v0", data(), expectile=1.0, reward_steps=1)


@case("algorithm arguments", "PIQL tau 0", r"tau")
def _piql_tau() -> Any:
    from sb3_cpl import PIQL

    return PIQL("MlpPolicy", "PointGoal-v0", data(), tau=0.0, reward_steps=1)


@case("algorithm arguments", "split(0)", r"val_fraction")
def _split0() -> Any:
    return data().split(0.0)


@case("algorithm arguments", "split of 4 segments", r"too few")
def _split_small() -> Any:
    return dataset(
        obs=np.zeros((4, 3, 4), np.float32),
        action=np.zeros((4, 3, 2), np.float32),
        pairs=np.array([[0, 1]]),
        label=np.ones(1, np.float32),
    ).split(0.2)


# ---------------------------------------------------------------------- model files
MODEL: Path | None = None


def model_file() -> Path:
    global MODEL
    if MODEL is None:
        MODEL = TMP / "cpl.zip"
        _cpl().save(MODEL)
    return MODEL


def edited(
    name: str, edit_data: Callable[[dict], None] | None = None, drop: str | None = None, raw: bytes | None = None
) -> Path:
    out = TMP / name
    with zipfile.ZipFile(model_file()) as zin, zipfile.ZipFile(out, "w") as zout:
        for item in zin.infolist():
            if item.filename == drop:
                continue
            content = zin.read(item.filename)
            if item.filename == "data":
                if raw is not None:
                    content = raw
                elif edit_data is not None:
                    d = json.loads(content)
                    edit_data(d)
                    content = json.dumps(d).encode()
            zout.writestr(item, content)
    return out


def _safe(path: Path, env: Any = "PointGoal-v0") -> Any:
    from sb3_cpl import CPL

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return CPL.load_safe(path, env)


def _kwargs(key: str, value: Any) -> Callable[[dict], None]:
    def edit(d: dict) -> None:
        d["policy_kwargs"][key] = value

    return edit


for _name, _kw, _pattern in [
    ("data not JSON", dict(raw=b"{oops"), r"not an SB3 model file"),
    ("data a JSON list", dict(raw=b"[1, 2]"), r"'data' is not a JSON object"),
    ("no data member", dict(drop="data"), r"no 'data' member|not an SB3 model"),
    ("no policy.pth", dict(drop="policy.pth"), r"do not fit|policy"),
    ("net_arch a string", dict(edit_data=_kwargs("net_arch", "big")), r"net_arch|do not fit"),
    ("activation_fn os.system", dict(edit_data=_kwargs("activation_fn", "<class 'os.system'>")), r"activation_fn"),
    ("features_dim 10**9", dict(edit_data=_kwargs("features_extractor_kwargs", {"features_dim": 10**9})), r"features_dim"),
    ("net_arch dict with 10**7", dict(edit_data=_kwargs("net_arch", {"pi": [10**7], "qf": [8]})), r"10000000"),
    ("contrastive_bias 5 in the file", dict(edit_data=lambda d: d.update(contrastive_bias=5)), r"contrastive_bias"),
    ("bc_data bogus in the file", dict(edit_data=lambda d: d.update(bc_data="bogus")), r"bc_data"),
    ("saved by another algorithm", dict(edit_data=lambda d: d.update(algorithm_name="PPO")), r"saved by PPO"),
]:
    case("model files", f"load_safe: {_name}", _pattern)(
        lambda kw=_kw, n=_name: _safe(edited(re.sub(r"\W", "_", n) + ".zip", **kw))
    )


@case("model files", "load: lr_warmup_steps -3 in the file", r"lr_warmup_steps")
def _load_warmup() -> Any:
    from sb3_cpl import CPL

    return CPL.load(edited("warm.zip", edit_data=lambda d: d.update(lr_warmup_steps=-3)))


@case("model files", "load_safe: a missing file", r"no such model file")
def _missing_model() -> Any:
    return _safe(TMP / "nope.zip")


@case("model files", "load_safe: a text file", r"not an SB3 model")
def _text_model() -> Any:
    (TMP / "text.zip").write_text("hello")
    return _safe(TMP / "text.zip")


@case("model files", "load_safe: weights of another shape", r"do not fit")
def _other_shape() -> Any:
    import io

    with zipfile.ZipFile(model_file()) as z:
        sd = th.load(io.BytesIO(z.read("policy.pth")), weights_only=True)
    key = next(iter(sd))
    sd[key] = th.zeros(3, 3)
    buf = io.BytesIO()
    th.save(sd, buf)
    out = TMP / "shape.zip"
    with zipfile.ZipFile(model_file()) as zin, zipfile.ZipFile(out, "w") as zout:
        for item in zin.infolist():
            zout.writestr(item, buf.getvalue() if item.filename == "policy.pth" else zin.read(item.filename))
    return _safe(out)


# ---------------------------------------------------------------------- rl-zoo3 run files
def _run_folder(name: str, args_yml: str | None = None, config_yml: str | None = None) -> Path:
    root = TMP / name
    run = root / "cpl" / "PointGoal-v0_1"
    (run / "PointGoal-v0").mkdir(parents=True, exist_ok=True)
    import shutil

    shutil.copy(model_file(), run / "PointGoal-v0.zip")
    ordered = collections.OrderedDict([("env", "PointGoal-v0"), ("env_kwargs", None)])
    (run / "PointGoal-v0" / "args.yml").write_text(args_yml if args_yml is not None else yaml.dump(ordered))
    if config_yml is not None:
        (run / "PointGoal-v0" / "config.yml").write_text(config_yml)
    return root


def _enjoy(root: Path) -> Any:
    from sb3_cpl.zoo import enjoy

    return enjoy(["--algo", "cpl", "--env", "PointGoal-v0", "-f", str(root), "--no-render", "-n", "3"])


for _name, _args, _config, _pattern in [
    ("args.yml: !!python/name", "env: !!python/name:os.system\nenv_kwargs: null\n", None, r"args\.yml: line 1"),
    ("args.yml: !!python/object/new", "env_kwargs: !!python/object/new:os.system [ls]\n", None, r"args\.yml: line 1"),
    ("args.yml: not YAML", "env: [unclosed\n", None, r"args\.yml: not valid YAML"),
    (
        "config.yml: callback subprocess.Popen",
        None,
        "callback: subprocess.Popen\n",
        r"field 'callback' names 'subprocess.Popen'",
    ),
    ("config.yml: vec_env_wrapper builtins.exec", None, "vec_env_wrapper: builtins.exec\n", r"field 'vec_env_wrapper'"),
    ("config.yml: normalize a call", None, "normalize: open('/etc/passwd')\n", r"field 'normalize'.*not a literal"),
    ("config.yml: !!python/module", None, "normalize: !!python/module:os\n", r"config\.yml: line 1"),
]:
    case("zoo run files", _name, _pattern)(
        lambda n=_name, a=_args, c=_config: _enjoy(_run_folder(re.sub(r"\W", "_", n), a, c))
    )


# ---------------------------------------------------------------------- importers and collection
@case("importers", "cpl npz without obs_1", r"obs_1|missing")
def _cpl_npz() -> Any:
    from sb3_cpl.data.formats import from_cpl_npz

    return from_cpl_npz(savez("cpl_bad.npz", action_1=np.zeros((2, 3, 1))))


@case("importers", "PT start index beyond the data", r"start_indices.*must start in")
def _pt_range() -> Any:
    from sb3_cpl.data.formats import from_preference_transformer

    traj = {"observations": np.zeros((20, 3), np.float32), "actions": np.zeros((20, 2), np.float32)}
    labels = {"start_indices": np.array([0]), "start_indices_2": np.array([18]), "human_label": np.array([1])}
    return from_preference_transformer(labels, traj, query_len=5)


@case("importers", "PT string labels", r"human_label.*numeric")
def _pt_strings() -> Any:
    from sb3_cpl.data.formats import from_preference_transformer

    traj = {"observations": np.zeros((20, 3), np.float32), "actions": np.zeros((20, 2), np.float32)}
    labels = {"start_indices": np.array([0]), "start_indices_2": np.array([10]), "human_label": np.array(["left"])}
    return from_preference_transformer(labels, traj, query_len=5)


@case("importers", "imitation preferences 2.0", r"preferences")
def _imitation_range() -> Any:
    from sb3_cpl.data.formats import from_imitation_pairs

    seg = np.zeros((2, 4, 3))
    act = np.zeros((2, 3, 1))
    return from_imitation_pairs({"obs_1": seg, "obs_2": seg, "act_1": act, "act_2": act, "preferences": np.array([2.0, 0.0])})


@case("importers", "trajectories of unequal lengths", r"actions|observations")
def _traj_lengths() -> Any:
    from sb3_cpl.data.formats import load_trajectories

    return load_trajectories({"observations": np.zeros((10, 3)), "actions": np.zeros((9, 2))})


for _name, _kw, _pattern in [
    ("gamma 2", dict(gamma=2.0), "gamma"),
    ("segment longer than the episode", dict(segment_length=50, episode_length=20), "episode_length"),
    ("teacher bogus", dict(teacher="bogus"), "teacher"),
    ("mistake_rate 1.5", dict(mistake_rate=1.5), "mistake_rate"),
    ("behaviour randm", dict(behaviour="randm"), "random"),
    ("n_pairs -1", dict(n_pairs=-1), "n_pairs"),
    ("temperature inf", dict(temperature=float("inf")), "temperature"),
    ("tie_tolerance -1", dict(tie_tolerance=-1.0), "tie_tolerance"),
    ("workers 0", dict(workers=0), "workers"),
    ("workers 2.5", dict(workers=2.5), "workers"),
]:

    def _collect(kw: dict[str, Any] = _kw) -> Any:
        from sb3_cpl.data import collect

        base: dict[str, Any] = dict(
            teacher="return", n_segments=4, n_episodes=2, n_pairs=2, segment_length=5, episode_length=20
        )
        base.update(behaviour="random", progress=False, workers=1)
        base.update(kw)
        return collect("Pendulum-v1", preset="dense", **base)

    case("collection", _name, _pattern)(_collect)


@case("collection", "preset bogus", r"preset")
def _preset() -> Any:
    from sb3_cpl.data import collect

    return collect("Pendulum-v1", preset="bogus", teacher="return", progress=False)


# ---------------------------------------------------------------------- the run
def run(verbose: bool) -> dict[str, int]:
    counts = {"tried": 0, "clear": 0, "silent": 0, "crash": 0}
    th.set_num_threads(1)
    for c in CASES:
        counts["tried"] += 1
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                c.fn()
        except CLEAR_KINDS as e:
            if re.search(c.pattern, str(e), re.IGNORECASE | re.DOTALL):
                counts["clear"] += 1
                if verbose:
                    print(f"  clear  [{c.group}] {c.name}: {type(e).__name__}: {str(e)[:160]}")
                continue
            counts["crash"] += 1
            print(f"  UNCLEAR [{c.group}] {c.name}: {type(e).__name__}: {str(e)[:300]}")
        except BaseException as e:  # noqa: BLE001  (what the red team counts)
            if isinstance(e, KeyboardInterrupt):
                raise
            counts["crash"] += 1
            print(f"  CRASH  [{c.group}] {c.name}: {type(e).__name__}: {str(e)[:300]}")
            if verbose:
                traceback.print_exc()
        else:
            counts["silent"] += 1
            print(f"  SILENT [{c.group}] {c.name}: accepted")
    return counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-v", "--verbose", action="store_true", help="print every case's message")
    args = parser.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    counts = run(args.verbose)
    print(f"tried {counts['tried']}, clear error {counts['clear']}, silent {counts['silent']}, crash {counts['crash']}")
    return 0 if counts["silent"] == counts["crash"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
