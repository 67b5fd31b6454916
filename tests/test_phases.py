"""Training phases: a phase that cannot fit the run is said (CPL/SFT BC, P-IQL's reward model); SFT's BC-on-all
pretraining (the paper code's) changes what each step trains on."""

import warnings

import pytest
import torch as th

from sb3_cpl import CPL, PIQL, SFT

TINY = dict(batch_size=8, policy_kwargs=dict(net_arch=[16]), seed=0)


def _no_warning(fn):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return fn()


def test_cpl_bc_steps_filling_the_run_warns_that_it_is_pure_bc(point_data):
    model = CPL("MlpPolicy", "PointGoal-v0", point_data, bc_steps=20, **TINY)
    with pytest.warns(UserWarning, match=r"CPL: bc_steps=20 >= total_timesteps=10: this run is pure behaviour cloning"):
        model.learn(10)
    assert not model._bc_done
    _no_warning(lambda: model.learn(15, reset_num_timesteps=False))  # steps 10..25: the CPL loss starts at 20
    assert model._bc_done
    _no_warning(lambda: CPL("MlpPolicy", "PointGoal-v0", point_data, bc_steps=5, **TINY).learn(10))


def test_sft_bc_steps_filling_the_run_warns_and_equals_bc_on_all(point_data):
    with pytest.warns(UserWarning, match=r"SFT: bc_steps=10 >= total_timesteps=10: this run is pure behaviour cloning"):
        pure = SFT("MlpPolicy", "PointGoal-v0", point_data, bc_steps=10, **TINY).learn(10)
    bc = SFT("MlpPolicy", "PointGoal-v0", point_data, bc_data="all", **TINY).learn(10)
    sft = SFT("MlpPolicy", "PointGoal-v0", point_data, **TINY).learn(10)
    pre = _no_warning(lambda: SFT("MlpPolicy", "PointGoal-v0", point_data, bc_steps=4, **TINY).learn(10))
    w = {name: m.policy.state_dict()["mu.weight"] for name, m in dict(pure=pure, bc=bc, sft=sft, pre=pre).items()}
    assert th.equal(w["pure"], w["bc"])  # the same batches as BC on all data: the same weights
    assert not th.equal(w["pre"], w["bc"]) and not th.equal(w["pre"], w["sft"])
    with pytest.raises(ValueError, match="bc_steps must be >= 0"):
        SFT("MlpPolicy", "PointGoal-v0", point_data, bc_steps=-1)


def test_sft_pretraining_trains_on_all_segments_then_on_the_preferred(point_data, monkeypatch):
    model = SFT("MlpPolicy", "PointGoal-v0", point_data, bc_steps=4, mode="comparison", **TINY)
    sampler = model.sampler
    calls: list[tuple[str, th.Tensor]] = []
    original = sampler.sample_segments
    winners = {int(i) for i in point_data.pairs[point_data.label >= 0.5, 1]} | {
        int(i) for i in point_data.pairs[point_data.label < 0.5, 0]
    }
    never_win = [i for i in range(len(point_data)) if i not in winners]
    assert never_win  # the data has segments that lose every comparison they are in

    def spy(n, bc_data="all"):
        seg = original(n, bc_data)
        calls.append((bc_data, seg.obs[:, 0]))
        return seg

    monkeypatch.setattr(sampler, "sample_segments", spy)
    model.learn(10)
    assert [c[0] for c in calls] == ["all"] * 4 + ["preferred"] * 6
    first_obs = th.as_tensor(point_data.obs[:, 0])
    loser_obs = first_obs[never_win]

    def n_losers(obs: th.Tensor) -> int:  # segments of the batch that never win a comparison
        return int((obs[:, None, :] == loser_obs[None]).all(-1).any(-1).sum())

    used_all = sum(n_losers(obs) for kind, obs in calls if kind == "all")
    used_pref = sum(n_losers(obs) for kind, obs in calls if kind == "preferred")
    segments = {kind: sum(obs.shape[0] for k, obs in calls if k == kind) for kind in ("all", "preferred")}
    assert segments == {"all": 4 * 8, "preferred": 6 * 8}
    assert used_all > 0 and used_pref == 0  # pretraining sees the losers too; SFT's phase only winners
    assert model.phase_data(3) == "all" and model.phase_data(4) == "preferred"


def test_piql_sequential_reward_phase_filling_the_run_warns(point_data):
    kw = dict(TINY, iql_batch_size=16, reward_schedule="sequential")
    model = PIQL("MlpPolicy", "PointGoal-v0", point_data, reward_steps=50, **kw)
    with pytest.warns(
        UserWarning,
        match=r"^P-IQL: the reward phase \(reward_steps=50: 50 reward-model steps to go\) fills all 10 steps.*IQL never",
    ):
        model.learn(10)
    assert model._reward_updates == 10 and not model.reward_done
    joint = PIQL("MlpPolicy", "PointGoal-v0", point_data, reward_steps=50, **dict(kw, reward_schedule="joint"))
    with pytest.warns(
        UserWarning, match=r"reward_steps=50 asks for 50 more reward-model steps but this learn\(\) has only 10"
    ):
        joint.learn(10)
    _no_warning(lambda: PIQL("MlpPolicy", "PointGoal-v0", point_data, **dict(kw, reward_schedule="joint")).learn(10))
    _no_warning(lambda: PIQL("MlpPolicy", "PointGoal-v0", point_data, reward_steps=4, **kw).learn(10))
