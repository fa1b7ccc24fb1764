"""exotherm's engine options beyond OmniSafe: the reward/cost normaliser rule and the corrected line search.

* ``algo_cfgs.reward_normalize_mode`` / ``cost_normalize_mode``: ``"omnisafe"`` (default:
  running mean/std, centred) and ``"scale"`` (SB3 VecNormalize: divide by the running std
  of the discounted return, clip 10), against hand-worked numbers, a float64 transcription
  of SB3's code and (where installed) SB3's VecNormalize itself, alone and inside the rollout.
* ``algo_cfgs.line_search_mode`` (PCPO, CPO): ``"corrected"`` shrinks the step where OmniSafe's
  search repeats it.
* Config: defaults are OmniSafe's, invisible in the resolved config; bad values are one-line errors.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from exotherm.algos import trust_region as tr
from exotherm.algos.normalize import (
    ReturnNormState,
    scalar_norm_init,
    scalar_push_apply,
    scale_init,
)
from exotherm.runconfig import RL_ALGORITHMS, load_config, to_dict


def _feed(mode, xs, dones, gamma):
    st = scalar_norm_init(mode)
    step = jax.jit(scalar_push_apply, static_argnums=(0, 4))
    out = []
    for x, d in zip(xs, dones, strict=True):
        st, y = step(mode, st, jnp.float32(x), jnp.asarray(d), gamma)
        out.append(float(y))
    return st, np.array(out)


# ----------------------------------------------------------------------------- hand-worked numbers


def test_omnisafe_rule_hand_worked():
    # x = 1: the first sample passes through unnormalised.
    # x = 3: mean 2, sample var ((1-2)^2 + (3-2)^2) / 1 = 2, (3 - 2) / sqrt 2 = 0.70711.
    # x = 8: mean 4, sample var (9 + 1 + 16) / 2 = 13, (8 - 4) / sqrt 13 = 1.10940.
    _, y = _feed("omnisafe", [1.0, 3.0, 8.0], [False] * 3, 0.5)
    np.testing.assert_allclose(y, [1.0, 1 / np.sqrt(2), 4 / np.sqrt(13)], rtol=1e-5)


def test_scale_rule_hand_worked():
    # gamma 0.5; RunningMeanStd starts at mean 0, var 1, count 1e-4 (its effect here is ~1e-4 relative).
    # x = -2: ret = -2; mean ~ -2, var = 1e-4 / 1.0001 * (1 + 4 / 1.0001) ~ 5e-4, -2 / 0.0224 ~ -89: clipped to -10.
    # x = -4: ret = 0.5 * -2 - 4 = -5; delta ~ -3, var ~ 1/2 * (5e-4 + 9/2) ~ 2.25, -4 / 1.5 = -2.6667; the
    #         episode ends: ret <- 0, mean ~ -3.5.
    # x = +1: ret = 1; delta ~ 4.5, var ~ 2/3 * (2.25 + 20.25/3) = 6, 1 / sqrt 6 = +0.40825 (not centred: a
    #         positive reward stays positive, and so would a negative one).
    st, y = _feed("scale", [-2.0, -4.0, 1.0], [False, True, False], 0.5)
    assert y[0] == -10.0
    np.testing.assert_allclose(y[1:], [-4 / 1.5, 1 / np.sqrt(6)], rtol=1e-3)
    assert float(st.ret) == 1.0 and int(st.count) == 3
    np.testing.assert_allclose([float(st.mean), float(st.var)], [-2.0, 6.0], rtol=1e-3)
    # without the episode end the return carries on: ret = -2.5 + 1 = -1.5, delta ~ 2,
    # var ~ 2/3 * (2.25 + 4/3) = 2.3889, 1 / sqrt(2.3889) = 0.64700
    _, y2 = _feed("scale", [-2.0, -4.0, 1.0], [False, False, False], 0.5)
    assert y2[2] == pytest.approx(1 / np.sqrt(2 / 3 * (2.25 + 4 / 3)), rel=1e-3)


def test_scale_rule_clips_at_ten_and_scales_by_the_return_std():
    st = scale_init()
    assert (float(st.mean), float(st.var), int(st.count), float(st.ret)) == (0.0, 1.0, 0, 0.0)
    # a constant reward r: the discounted return grows, so its std is not |r|-sized and the output is not 1
    rs = [-1.0] * 400
    st, y = _feed("scale", rs, [False] * 400, 0.99)
    assert np.all(y < 0) and y.min() >= -10.0
    rets = np.array([-(1 - 0.99 ** (k + 1)) / 0.01 for k in range(400)])
    assert float(st.var) == pytest.approx(np.var(rets), rel=2e-3)
    assert y[-1] == pytest.approx(-1 / np.sqrt(np.var(rets)), rel=2e-3)


# ----------------------------------------------------------------------------- against SB3's code


class SB3RewardNormalizer:
    """stable_baselines3 2.x ``VecNormalize`` reward path, one env, float64 (transcribed)."""

    def __init__(self, gamma, clip=10.0, epsilon=1e-8):
        self.mean, self.var, self.count = 0.0, 1.0, 1e-4  # RunningMeanStd(epsilon=1e-4, shape=())
        self.gamma, self.clip, self.epsilon, self.returns = gamma, clip, epsilon, 0.0

    def step(self, reward, done):
        self.returns = self.returns * self.gamma + reward  # _update_reward
        batch_mean, batch_var, batch_count = self.returns, 0.0, 1  # ret_rms.update(np.array([returns]))
        delta = batch_mean - self.mean
        tot = self.count + batch_count
        new_mean = self.mean + delta * batch_count / tot
        m_2 = self.var * self.count + batch_var * batch_count + delta**2 * self.count * batch_count / tot
        self.mean, self.var, self.count = new_mean, m_2 / tot, tot
        out = np.clip(reward / np.sqrt(self.var + self.epsilon), -self.clip, self.clip)  # normalize_reward
        if done:
            self.returns = 0.0
        return out


def _reward_stream(n=600, seed=0):
    rng = np.random.default_rng(seed)
    rewards = np.where(rng.random(n) < 0.05, -rng.uniform(1e3, 5e4, n), -rng.uniform(0, 300, n))
    dones = rng.random(n) < 0.02
    return rewards, dones


def test_scale_rule_matches_sb3_transcription():
    rewards, dones = _reward_stream()
    ref = SB3RewardNormalizer(0.995)
    want = np.array([ref.step(r, d) for r, d in zip(rewards, dones, strict=True)])
    st, got = _feed("scale", rewards, dones, 0.995)
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=1e-5)
    np.testing.assert_allclose([float(st.mean), float(st.var)], [ref.mean, ref.var], rtol=2e-4)


def test_scale_rule_matches_sb3_vecnormalize():
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    rewards, dones = _reward_stream(300, seed=3)

    class Scripted(gym.Env):
        observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        i = 0

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return np.zeros(1, np.float32), {}

        def step(self, action):
            r, d = float(rewards[Scripted.i]), bool(dones[Scripted.i])
            Scripted.i += 1
            return np.zeros(1, np.float32), r, d, False, {}

    venv = VecNormalize(DummyVecEnv([Scripted]), norm_obs=False, norm_reward=True, gamma=0.995)
    venv.reset()
    want = np.array([venv.step(np.zeros((1, 1), np.float32))[1][0] for _ in range(len(rewards))])
    _, got = _feed("scale", rewards, dones, 0.995)
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=1e-5)


# ----------------------------------------------------------------------------- inside the rollout


def test_rollout_scale_mode_normalises_like_sb3_and_resets_each_epoch():
    from exotherm.algos.engine import Engine
    from exotherm.algos.rollout import rollout

    cfg = load_config("PPO", {"algo_cfgs.steps_per_epoch": 700, "train_cfgs.total_steps": 1400,
                              "algo_cfgs.reward_normalize_mode": "scale", "algo_cfgs.cost_normalize_mode": "scale"})
    eng = Engine(cfg)
    carry = eng._init_one(jax.random.PRNGKey(0))
    assert isinstance(carry.norms.reward, ReturnNormState) and isinstance(carry.norms.cost, ReturnNormState)
    refs = {"reward": SB3RewardNormalizer(0.995), "cost": SB3RewardNormalizer(0.995)}
    norms = carry.norms
    for epoch in range(2):
        traj, norms, _ = rollout(jax.random.PRNGKey(10 + epoch), carry.algo.params.actor, norms, carry.window,
                                 eng.cfg, eng.env, eng.env_params)
        done = np.asarray(traj.terminated | traj.truncated)
        assert done.any()  # an episode ended inside the epoch: the reset of the return is exercised
        for what, raw, seen in (("reward", traj.raw_reward, traj.reward), ("cost", traj.raw_cost, traj.cost)):
            ref = refs[what]
            ref.returns = 0.0  # every epoch starts with env.reset(), which restarts SB3's return
            want = [ref.step(float(x), bool(d)) for x, d in zip(np.asarray(raw), done, strict=True)]
            np.testing.assert_allclose(np.asarray(seen), want, rtol=1e-3, atol=1e-5)
        assert float(norms.reward.mean) == pytest.approx(refs["reward"].mean, rel=1e-3)
        assert int(norms.reward.count) == 700 * (epoch + 1)
    assert np.all(np.asarray(traj.reward)[np.asarray(traj.raw_reward) < 0] < 0)  # not centred


def test_rollout_default_mode_is_omnisafes_normaliser():
    from exotherm.algos.engine import Engine
    from exotherm.algos.normalize import NormState

    cfg = load_config("PPO", {"algo_cfgs.steps_per_epoch": 700, "train_cfgs.total_steps": 1400})
    carry = Engine(cfg)._init_one(jax.random.PRNGKey(0))
    assert type(carry.norms.reward) is NormState and type(carry.norms.cost) is NormState


# ----------------------------------------------------------------------------- config


def test_defaults_are_omnisafes_and_invisible():
    for algo in RL_ALGORITHMS:
        cfg = load_config(algo)
        a = cfg.algo_cfgs
        assert a.reward_normalize_mode == "omnisafe" and a.cost_normalize_mode == "omnisafe"
        assert a.line_search_mode == ("omnisafe" if algo in ("PCPO", "CPO") else None)
        d = to_dict(cfg)["algo_cfgs"]
        assert not {"reward_normalize_mode", "cost_normalize_mode", "line_search_mode"} & set(d)
        explicit = {"algo_cfgs.reward_normalize_mode": "omnisafe", "algo_cfgs.cost_normalize_mode": "omnisafe"}
        if algo in ("PCPO", "CPO"):
            explicit["algo_cfgs.line_search_mode"] = "omnisafe"
        assert load_config(algo, explicit) == cfg


def test_non_default_values_round_trip(tmp_path):
    import yaml

    cfg = load_config("PCPO", {"algo_cfgs.reward_normalize_mode": "scale", "algo_cfgs.line_search_mode": "corrected"})
    d = to_dict(cfg)["algo_cfgs"]
    assert d["reward_normalize_mode"] == "scale" and d["line_search_mode"] == "corrected"
    assert "cost_normalize_mode" not in d
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(to_dict(cfg)))
    assert load_config("PCPO", path=tmp_path / "config.yaml") == cfg


def test_override_keys_are_to_dicts_keys_plus_the_additions():
    from exotherm.runconfig import override_keys

    def flat(d, prefix=""):
        out = set()
        for k, v in d.items():
            out |= flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}"}
        return out

    for algo in RL_ALGORITHMS:
        extra = {"algo_cfgs.reward_normalize_mode", "algo_cfgs.cost_normalize_mode", "algo_cfgs.observe_jump",
                 *(f"shield_cfgs.{k}" for k in ("enabled", "margin", "noise_sigmas", "penalty", "safe_set"))}
        if algo in ("PCPO", "CPO"):
            extra.add("algo_cfgs.line_search_mode")
        assert override_keys(algo) == flat(to_dict(load_config(algo))) | extra


@pytest.mark.parametrize(("algo", "override", "needle"), [
    ("PPO", {"algo_cfgs.reward_normalize_mode": "sb3"},
     "algo_cfgs.reward_normalize_mode must be one of ['omnisafe', 'scale'], got 'sb3'"),
    ("PPOLag", {"algo_cfgs.cost_normalize_mode": 1}, "algo_cfgs.cost_normalize_mode must be one of"),
    ("CPO", {"algo_cfgs.line_search_mode": "fixed"},
     "algo_cfgs.line_search_mode must be one of ['omnisafe', 'corrected'], got 'fixed'"),
    ("PPO", {"algo_cfgs.line_search_mode": "corrected"}, "unknown key algo_cfgs.line_search_mode"),
    ("P3O", {"algo_cfgs.reward_normalize_mode": "scale", "algo_cfgs.reward_normalize": "false"},
     "algo_cfgs.reward_normalize_mode=scale needs algo_cfgs.reward_normalize: true"),
])
def test_bad_values_are_one_line_errors(algo, override, needle):
    with pytest.raises(ValueError) as e:
        load_config(algo, override)
    assert needle in str(e.value) and "\n" not in str(e.value)


# ----------------------------------------------------------------------------- the corrected line search


def _ev(kl_inf_above, kl_scale=0.001):
    def evaluate(theta):
        t = theta[0]
        kl = jnp.where(t > kl_inf_above, jnp.inf, kl_scale * t**2)
        return tr.Evaluation(-t, 0.0 * t, kl, jnp.asarray(True))

    return evaluate


def _search(evaluate, corrected, steps=20):
    step, acc, kl = tr.cpo_line_search(evaluate, jnp.zeros(1), jnp.ones(1), jnp.float32(-1.0), jnp.int32(3), 0.01,
                                       jnp.float32(0.0), jnp.float32(0.0), steps, corrected=corrected)
    return float(step[0]), int(acc), float(kl)


def test_corrected_line_search_shrinks_where_omnisafes_repeats():
    # KL is inf beyond frac 0.3: OmniSafe's search repeats the full step 20 times and takes no step;
    # the corrected one rejects 1, 0.8, ..., 0.8^5 = 0.328 and accepts 0.8^6 = 0.262 (the 7th trial)
    assert _search(_ev(0.3), corrected=False)[:2] == (0.0, 0)
    step, acc, kl = _search(_ev(0.3), corrected=True)
    assert acc == 7 and step == pytest.approx(0.8**6, rel=1e-6) and kl == pytest.approx(0.001 * 0.8**12, rel=1e-5)
    # a finite KL everywhere: both searches are the same
    assert _search(_ev(np.inf, 0.04), False) == _search(_ev(np.inf, 0.04), True)
    # still nothing within total_steps: no step
    assert _search(_ev(1e-9), corrected=True, steps=10)[:2] == (0.0, 0)


@pytest.mark.parametrize("method", ["pcpo", pytest.param("cpo", marks=pytest.mark.slow)])
def test_second_order_step_moves_with_the_corrected_search(method):
    """EpCost far above d (the CSTR's first epochs): OmniSafe's search takes no step, the corrected one does."""
    from exotherm.algos import common
    from exotherm.algos import networks as nets

    n = 200
    ks = jax.random.split(jax.random.PRNGKey(1), 4)
    results = {}
    for mode in ("omnisafe", "corrected"):
        cfg = load_config(method.upper(), {"algo_cfgs.line_search_mode": mode})
        actor = nets.init_actor_critic(jax.random.PRNGKey(0), cfg.model_cfgs, 3, 1).actor
        obs = jax.random.normal(ks[0], (n, 3))
        mean, std = nets.actor_dist(actor, obs)
        act = mean + std * jax.random.normal(ks[1], (n, 1))
        adv_c = jax.random.normal(ks[3], (n,))
        z = jnp.zeros(n)
        batch = common.Batch(obs, act, nets.gaussian_log_prob(mean, std, act), jax.random.normal(ks[2], (n,)),
                             adv_c - adv_c.mean(), z, z, z, jnp.float32(0), jnp.float32(2500.0), jnp.float32(300),
                             jnp.int32(0))
        _, m = jax.jit(lambda a, b, cfg=cfg: tr.actor_step(a, b, cfg, method))(actor, batch)
        results[mode] = {k: float(m[k]) for k in ("Misc/AcceptanceStep", "Misc/FinalStepNorm", "Train/KL")}
    if method == "pcpo":
        # PCPO's projection on c = 2420 sends the first trial's log-std to overflow (KL NaN): OmniSafe's
        # search stops there; the corrected one backtracks to a step inside the trust region
        assert results["omnisafe"]["Misc/AcceptanceStep"] == 0 and results["omnisafe"]["Misc/FinalStepNorm"] == 0
        got = results["corrected"]
        assert got["Misc/AcceptanceStep"] > 1 and got["Misc/FinalStepNorm"] > 0 and 0 <= got["Train/KL"] <= 0.01
    else:
        # CPO's case 0 step -sqrt(2 delta / s) p has a finite KL: both searches accept the same trial
        assert results["omnisafe"] == results["corrected"] and results["omnisafe"]["Misc/AcceptanceStep"] == 1
