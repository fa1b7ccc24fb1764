"""exotherm's constrained updates against OmniSafe 0.5.0's own code on identical inputs.

Needs the reference environment ``.venv-omnisafe`` (``make omnisafe``); skipped without it.
The same actor weights and batch go to both sides: OmniSafe's classes run in
``.venv-omnisafe`` through ``tests/omnisafe_golden.py``; here the JAX functions.  Compared:
the Lagrange multiplier (Adam, SGD, upper bound) and the PID Lagrangian over a cost
sequence, conjugate gradients, one CPO and one PCPO actor update (``_update_actor``: CG on
Fisher-vector products, case selection, dual solution or projection, line search) for
several Jc, the PPO, FOCOPS and P3O actor losses with their gradients, GAE with value targets
and discounted returns over an epoch cut into paths (``OnPolicyBuffer.finish_path``), and the
running normaliser over observation, reward and cost sequences (``Normalizer``).
"""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from exotherm.algos import common, focops, p3o
from exotherm.algos import gae as gae_mod
from exotherm.algos import lagrange as lg
from exotherm.algos import networks as nets
from exotherm.algos import normalize as nz
from exotherm.algos import trust_region as tr
from exotherm.runconfig import load_config

REPO = Path(__file__).resolve().parent.parent
OMNI_PY = REPO / ".venv-omnisafe" / "bin" / "python"
pytestmark = pytest.mark.skipif(not OMNI_PY.exists(), reason="needs .venv-omnisafe (make omnisafe)")

S, MB = 1000, 64
JCS = (2000.0, 81.0, 80.0128, 79.987, 60.0, 10.0)  # CPO cases 0, 0, 1, 2, 3, 3
COSTS = np.array([2500, 2400, 1900, 700, 300, 120, 85, 79, 60, 40, 75, 90, 82, 20, 0, 0, 10, 80, 95, 300],
                 np.float32)


def _actor_np(actor: dict, prefix: str) -> dict:
    out = {f"{prefix}n_layers": np.asarray(len(actor["mean"]))}
    for i, layer in enumerate(actor["mean"]):
        out[f"{prefix}w{i}"] = np.asarray(layer["w"])
        out[f"{prefix}b{i}"] = np.asarray(layer["b"])
    out[f"{prefix}log_std"] = np.asarray(actor["log_std"])
    return out


def _inputs():
    cfg = load_config("CPO")
    k = jax.random.split(jax.random.PRNGKey(42), 8)
    actor = nets.init_actor_critic(k[0], cfg.model_cfgs, 3, 1).actor
    actor["log_std"] = jnp.array([-0.3], jnp.float32)
    # an "old" actor a little away from the current one (FOCOPS' pi_old)
    old = jax.tree_util.tree_map(lambda x, kk=k[1]: x + 0.05 * jax.random.normal(kk, x.shape), actor)
    obs = jax.random.normal(k[2], (S, 3))
    mean, std = nets.actor_dist(actor, obs)
    act = mean + std * jax.random.normal(k[3], (S, 1))
    logp = nets.gaussian_log_prob(mean, std, act)  # behaviour = current policy, as at update time
    adv_r = jax.random.normal(k[4], (S,))
    adv_r = (adv_r - adv_r.mean()) / adv_r.std()
    adv_c = 3.0 * jax.random.normal(k[5], (S,)) + 0.5 * adv_r
    adv_c = adv_c - adv_c.mean()
    logp_mb = logp + 0.1 * jax.random.normal(k[6], (S,))  # ratio != 1 for the first-order losses
    H = np.asarray(jax.random.normal(k[7], (10, 10)))
    H = H @ H.T / 10 + np.eye(10)
    inp = {
        **_gae_inputs(), **_norm_inputs(),
        "ppo_clip": np.asarray(0.15), "ppo_entropy_coef": np.asarray(0.01),
        "obs": np.asarray(obs), "act": np.asarray(act), "logp": np.asarray(logp), "adv_r": np.asarray(adv_r),
        "adv_c": np.asarray(adv_c), "jcs": np.asarray(JCS, np.float32), "activation": np.asarray("tanh"),
        "fvp_sample_freq": np.asarray(1), "cg_iters": np.asarray(15), "cg_damping": np.asarray(0.1),
        "target_kl": np.asarray(0.01), "lag_init": np.asarray(0.001), "lag_costs": COSTS,
        "cg_H": H.astype(np.float32), "cg_b": np.linspace(-1, 1, 10).astype(np.float32),
        "logp_fo": np.asarray(logp_mb), "mb": np.asarray(MB), "nu": np.asarray(0.7),
        "focops_eta": np.asarray(0.045), "p3o_jc": np.asarray(79.5),
        **_actor_np(actor, "a_"), **_actor_np(old, "o_"),
    }
    return inp, actor, old, logp_mb


def _gae_inputs() -> dict:
    """One epoch of 400 steps in paths: terminations (bootstrap 0), truncations and the epoch end."""
    rng = np.random.default_rng(7)
    n = 400
    path_end = np.zeros(n, bool)
    path_end[[37, 38, 120, 299, 300, 351, n - 1]] = True
    boot_r = np.where(rng.random(n) < 0.4, 0.0, rng.normal(-50.0, 20.0, n))  # some ends are terminations
    boot_c = np.where(boot_r == 0.0, 0.0, rng.exponential(5.0, n))
    reward = np.where(rng.random(n) < 0.05, -1e3 * rng.random(n), -rng.exponential(3.0, n))
    cost = np.where(rng.random(n) < 0.1, 1.0, 0.0)
    f = np.float32
    return {"gae_reward": reward.astype(f), "gae_cost": cost.astype(f), "gae_value_r": rng.normal(-40, 15, n).astype(f),
            "gae_value_c": rng.exponential(3.0, n).astype(f), "gae_boot_r": boot_r.astype(f),
            "gae_boot_c": boot_c.astype(f), "gae_path_end": path_end, "gae_gamma": np.asarray(0.995),
            "gae_lam": np.asarray(0.97), "gae_lam_c": np.asarray(0.95)}


def _norm_inputs() -> dict:
    """Observations at the reactor's scales; rewards with runaway-sized outliers; mostly-zero costs."""
    rng = np.random.default_rng(3)
    f = np.float32
    obs = rng.normal([0.8, 360.0, 0.0], [0.1, 5.0, 0.5], size=(300, 3))
    reward = np.where(rng.random(300) < 0.03, -5e3, -rng.exponential(4.0, 300))
    cost = np.where(rng.random(300) < 0.2, 1.0, 0.0)
    cost[:3] = 0.0  # a constant start: the std floor (1e-2) is what divides
    return {"norm_obs": obs.astype(f), "norm_reward": reward.astype(f), "norm_cost": cost.astype(f)}


@functools.cache
def _golden(tmp: str):
    inp, actor, old, logp_mb = _inputs()
    src, dst = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
    np.savez(src, **inp)
    res = subprocess.run([str(OMNI_PY), str(REPO / "tests" / "omnisafe_golden.py"), str(src), str(dst)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return inp, actor, old, dict(np.load(dst))


@pytest.fixture(scope="module")
def golden(tmp_path_factory):
    return _golden(str(tmp_path_factory.mktemp("omnisafe_golden")))


def test_lagrange_matches_omnisafe(golden):
    *_, out = golden
    for name, over in (("adam", {}), ("sgd", {"lambda_optimizer": "SGD"}),
                       ("adam_ub", {"lagrangian_upper_bound": "2.0"})):
        lc = load_config("PPOLag", {f"lagrange_cfgs.{k}": v for k, v in over.items()}).lagrange_cfgs
        s, seq = lg.lagrange_init(lc), []
        for jc in COSTS:
            s = lg.lagrange_update(s, jc, lc)
            seq.append(float(s.multiplier))
        np.testing.assert_allclose(seq, out[f"lag_{name}"], rtol=2e-5, atol=1e-6, err_msg=name)


def test_pid_lagrangian_matches_omnisafe(golden):
    *_, out = golden
    for i, (sum_norm, diff_norm, delay) in enumerate(((True, False, 10), (False, False, 3), (False, True, 2))):
        lc = load_config("CPPOPID", {"lagrange_cfgs.sum_norm": str(sum_norm).lower(),
                                     "lagrange_cfgs.diff_norm": str(diff_norm).lower(),
                                     "lagrange_cfgs.pid_d_delay": str(delay),
                                     "lagrange_cfgs.penalty_max": "0.7"}).lagrange_cfgs
        s, seq = lg.pid_init(lc), []
        for jc in COSTS:
            s = lg.pid_update(s, jc, lc)
            seq.append(float(s.multiplier))
        np.testing.assert_allclose(seq, out[f"pid_{i}"], rtol=1e-5, atol=1e-5, err_msg=str(i))


def test_conjugate_gradients_match_omnisafe(golden):
    inp, *_, out = golden
    H = jnp.asarray(inp["cg_H"])
    x = tr.conjugate_gradients(lambda v: H @ v, jnp.asarray(inp["cg_b"]), 15)
    np.testing.assert_allclose(x, out["cg_x"], rtol=1e-4, atol=1e-6)


@functools.cache
def _jit_actor_step(method: str):
    cfg = load_config(method.upper())
    return jax.jit(lambda a, b: tr.actor_step(a, b, cfg, method))


@pytest.mark.parametrize("method", ["cpo", "pcpo"])
@pytest.mark.parametrize("j", range(len(JCS)))
def test_second_order_actor_update_matches_omnisafe(golden, method, j):
    inp, actor, _, out = golden
    zeros = jnp.zeros(S)
    batch = common.Batch(jnp.asarray(inp["obs"]), jnp.asarray(inp["act"]), jnp.asarray(inp["logp"]),
                         jnp.asarray(inp["adv_r"]), jnp.asarray(inp["adv_c"]), zeros, zeros, zeros,
                         jnp.float32(0), jnp.float32(JCS[j]), jnp.float32(300), jnp.int32(0))
    new, m = _jit_actor_step(method)(actor, batch)
    tag = f"{method}{j}_"
    assert int(m["Misc/OptimCase"]) == int(out[tag + "Misc/OptimCase"])
    for key in ("Misc/q", "Misc/r", "Misc/s"):
        np.testing.assert_allclose(float(m[key]), float(out[tag + key]), rtol=2e-3, atol=1e-7, err_msg=key)
    ref = {k[len(tag):]: v for k, v in out.items() if k.startswith(tag) and "/" not in k}
    got = _actor_np(new, "")
    old = _actor_np(actor, "")
    if method == "pcpo" and JCS[j] == 80.0128:
        # c = 0.0128 > 0: the cost surrogate may not rise at all, the projected step raises it
        # at second order, and the search shrinks the step until the change is float32
        # rounding noise (steps ~70-80 of 200), where torch and XLA round differently: both
        # sides must end there, with a step below 1e-6 of the one accepted at Jc = 81.
        full = np.sqrt(sum(((out[f"{method}1_{k}"] - old[k]) ** 2).sum() for k in ref))
        for side, params, k_acc in (("exotherm", got, m["Misc/AcceptanceStep"]),
                                    ("omnisafe", ref, out[tag + "Misc/AcceptanceStep"])):
            norm = np.sqrt(sum(((params[k] - old[k]) ** 2).sum() for k in ref))
            assert int(k_acc) > 50 and norm < 1e-6 * full, (side, int(k_acc), norm, full)
        return
    assert int(m["Misc/AcceptanceStep"]) == int(out[tag + "Misc/AcceptanceStep"])
    if method == "cpo":
        for key in ("Misc/Lambda_star", "Misc/Nu_star"):
            np.testing.assert_allclose(float(m[key]), float(out[tag + key]), rtol=5e-3, atol=1e-6, err_msg=key)
    # the parameter step, layer by layer
    scale = max(np.abs(ref[k] - old[k]).max() for k in ref)
    for k in ref:
        np.testing.assert_allclose(got[k] - old[k], ref[k] - old[k], rtol=5e-3, atol=5e-3 * scale + 1e-7,
                                   err_msg=f"{method} Jc={JCS[j]} {k}")


def _grads_np(g: dict) -> dict:
    out = {}
    for i, layer in enumerate(g["mean"]):
        out[f"gw{i}"] = np.asarray(layer["w"])
        out[f"gb{i}"] = np.asarray(layer["b"])
    out["glog_std"] = np.asarray(g["log_std"])
    return out


def _minibatch(inp):
    sl = slice(0, MB)
    logp = inp["logp_fo"]  # the first-order losses are evaluated with ratio != 1
    return common.Minibatch(jnp.asarray(inp["obs"][sl]), jnp.asarray(inp["act"][sl]), jnp.asarray(logp[sl]),
                            jnp.asarray(inp["adv_r"][sl]), jnp.asarray(inp["adv_c"][sl]), jnp.zeros(MB),
                            jnp.zeros(MB), jnp.ones(MB))


def test_focops_loss_and_gradient_match_omnisafe(golden):
    inp, actor, old, out = golden
    cfg = load_config("FOCOPS", {"algo_cfgs.focops_eta": "0.045", "algo_cfgs.entropy_coef": "0.01"})
    mb = _minibatch(inp)
    ctx = (cfg, jnp.float32(0.7), old)
    loss, g = jax.jit(jax.value_and_grad(lambda a: focops.actor_loss(a, mb, ctx)[0]))(actor)
    assert float(loss) == pytest.approx(float(out["focops_loss"]), rel=1e-4, abs=1e-6)
    for k, v in _grads_np(g).items():
        ref = out[f"focops_{k}"]
        np.testing.assert_allclose(v, ref, rtol=1e-3, atol=1e-4 * np.abs(ref).max() + 1e-7, err_msg=k)


def test_p3o_loss_and_gradient_match_omnisafe(golden):
    inp, actor, _, out = golden
    cfg = load_config("P3O")
    mb = _minibatch(inp)
    loss, g = jax.jit(jax.value_and_grad(lambda a: p3o.actor_loss(a, mb, (cfg, jnp.float32(79.5)))[0]))(actor)
    assert float(loss) == pytest.approx(float(out["p3o_loss"]), rel=1e-4, abs=1e-6)
    for k, v in _grads_np(g).items():
        ref = out[f"p3o_{k}"]
        np.testing.assert_allclose(v, ref, rtol=1e-3, atol=1e-4 * np.abs(ref).max() + 1e-7, err_msg=k)


def test_ppo_loss_and_gradient_match_omnisafe(golden):
    inp, actor, _, out = golden
    cfg = load_config("PPO", {"algo_cfgs.clip": str(float(inp["ppo_clip"])),
                              "algo_cfgs.entropy_coef": str(float(inp["ppo_entropy_coef"]))})
    mb = _minibatch(inp)
    loss, g = jax.jit(jax.value_and_grad(lambda a: common.clip_surrogate_loss(a, mb, mb.adv_r, cfg)[0]))(actor)
    assert float(loss) == pytest.approx(float(out["ppo_loss"]), rel=1e-4, abs=1e-6)
    for k, v in _grads_np(g).items():
        ref = out[f"ppo_{k}"]
        np.testing.assert_allclose(v, ref, rtol=1e-3, atol=1e-4 * np.abs(ref).max() + 1e-7, err_msg=k)


@pytest.mark.parametrize("signal", ["r", "c"])
def test_gae_matches_omnisafe_buffer(golden, signal):
    inp, *_, out = golden
    rew = inp["gae_reward"] if signal == "r" else inp["gae_cost"]
    lam = float(inp["gae_lam"] if signal == "r" else inp["gae_lam_c"])
    adv, target, ret = gae_mod.gae(rew, inp[f"gae_value_{signal}"], inp[f"gae_boot_{signal}"],
                                   inp["gae_path_end"], float(inp["gae_gamma"]), lam)
    for got, key in ((adv, f"adv_{signal}"), (target, f"target_value_{signal}")):
        ref = out[f"gae_{key}"]
        np.testing.assert_allclose(np.asarray(got), ref, rtol=1e-4, atol=1e-4 * np.abs(ref).max(), err_msg=key)
    if signal == "r":  # OmniSafe keeps the discounted return of the reward only
        ref = out["gae_discounted_ret"]
        np.testing.assert_allclose(np.asarray(ret), ref, rtol=1e-4, atol=1e-4 * np.abs(ref).max())


@pytest.mark.parametrize("name", ["obs", "reward", "cost"])
def test_normaliser_matches_omnisafe(golden, name):
    inp, *_, out = golden
    xs = inp[f"norm_{name}"]
    step = jax.jit(nz.norm_push_apply)
    st, got = nz.norm_init(xs.shape[1:]), []
    for x in xs:
        st, y = step(st, jnp.asarray(x))
        got.append(np.asarray(y))
    ref = out[f"norm_{name}"]
    np.testing.assert_array_equal(got[0], xs[0])  # the first sample passes through unchanged
    np.testing.assert_allclose(np.stack(got), ref, rtol=1e-4, atol=1e-4)
