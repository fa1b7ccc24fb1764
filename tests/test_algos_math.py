"""The math of the constrained updates against hand-computed values and closed forms.

Lagrange (sign, projection, torch-Adam step), PID Lagrangian (hand-worked steps), conjugate
gradient (direct solve), the PCPO and CPO steps (closed-form solutions of their quadratic
subproblems, feasible and infeasible), the FOCOPS and P3O losses on fixed arrays.
"""

from __future__ import annotations

import math
from collections import deque
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from exotherm.algos import lagrange as lg
from exotherm.algos.config import load_config


def _lc(**kw):
    return load_config("PPOLag", {f"lagrange_cfgs.{k}": v for k, v in kw.items()}).lagrange_cfgs


# ----------------------------------------------------------------------------- Lagrange


def test_lagrange_init_and_sign():
    lc = _lc()
    s = lg.lagrange_init(lc)
    assert float(s.multiplier) == pytest.approx(0.001)
    # loss -lambda (Jc - d): its gradient is -(Jc - d), so lambda grows while Jc > d
    g = jax.grad(lg.lagrange_loss)(jnp.float32(0.5), jnp.float32(100.0), 80.0)
    assert float(g) == pytest.approx(-20.0)
    assert float(lg.lagrange_update(s, 100.0, lc).multiplier) > 0.001
    assert float(lg.lagrange_update(s, 60.0, lc).multiplier) < 0.001


def test_lagrange_adam_steps_by_hand():
    lc = _lc()  # Adam, lr 0.035, cost_limit 80, init 0.001
    s = lg.lagrange_init(lc)
    # step 1, Jc = 100: g = -20, m = -2, v = 0.4, m_hat = -20, v_hat = 400
    s = lg.lagrange_update(s, 100.0, lc)
    lam1 = 0.001 - 0.035 * (-2.0 / 0.1) / (math.sqrt(0.4) / math.sqrt(0.001) + 1e-8)
    assert lam1 == pytest.approx(0.036)
    assert float(s.multiplier) == pytest.approx(lam1, rel=1e-6)
    # step 2, Jc = 60: g = +20
    m = 0.9 * -2.0 + 0.1 * 20.0
    v = 0.999 * 0.4 + 0.001 * 400.0
    bc1, bc2 = 1 - 0.9**2, 1 - 0.999**2
    lam2 = lam1 - (0.035 / bc1) * m / (math.sqrt(v) / math.sqrt(bc2) + 1e-8)
    s = lg.lagrange_update(s, 60.0, lc)
    assert float(s.multiplier) == pytest.approx(lam2, rel=1e-5)
    assert int(s.step) == 2 and float(s.exp_avg) == pytest.approx(m) and float(s.exp_avg_sq) == pytest.approx(v)


def test_lagrange_projection_and_upper_bound():
    lc = _lc()
    s = lg.lagrange_update(lg.lagrange_init(lc), 0.0, lc)  # 0.001 - 0.035 < 0
    assert float(s.multiplier) == 0.0
    # the clamp does not reset the moments (torch clamps param.data only)
    assert float(s.exp_avg) == pytest.approx(8.0)
    # FOCOPS: lagrangian_upper_bound 2.0
    fc = load_config("FOCOPS", {"lagrange_cfgs.lagrangian_multiplier_init": "1.99"}).lagrange_cfgs
    s = lg.lagrange_update(lg.lagrange_init(fc), 500.0, fc)
    assert float(s.multiplier) == 2.0
    # a negative init is clamped to 0 by OmniSafe's max(init, 0); the loader rejects it anyway
    assert float(lg.lagrange_init(SimpleNamespace(lagrangian_multiplier_init=-1.0)).multiplier) == 0.0


def test_lagrange_sgd_and_nan():
    lc = _lc(lambda_optimizer="SGD", lambda_lr="0.01")
    s = lg.lagrange_update(lg.lagrange_init(lc), 90.0, lc)
    assert float(s.multiplier) == pytest.approx(0.001 + 0.01 * 10.0)
    s2 = lg.lagrange_update(s, jnp.nan, lc)
    assert s2 == s or all(np.array_equal(a, b) for a, b in zip(s2, s, strict=True))


def test_lagrange_jit_vmap():
    lc = _lc()
    f = jax.jit(jax.vmap(lambda st, c: lg.lagrange_update(st, c, lc)))
    s0 = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), lg.lagrange_init(lc))
    s = f(s0, jnp.array([100.0, 0.0]))
    np.testing.assert_allclose(s.multiplier, [0.036, 0.0], rtol=1e-6)


def test_penalised_advantage():
    out = lg.penalised_advantage(jnp.array([1.0, -2.0]), jnp.array([3.0, 1.0]), 0.5)
    np.testing.assert_allclose(out, [(1 - 1.5) / 1.5, (-2 - 0.5) / 1.5], rtol=1e-6)


# ----------------------------------------------------------------------------- PID Lagrangian


def _pid_cfg(**kw):
    return load_config("CPPOPID", {f"lagrange_cfgs.{k}": v for k, v in kw.items()}).lagrange_cfgs


class _RefPID:
    """A line-by-line Python float64 transcription of OmniSafe 0.5.0's PIDLagrangian.pid_update."""

    def __init__(self, c):
        self.c = c
        self.pid_i = c.lagrangian_multiplier_init
        self.ds = deque([0.0], maxlen=c.pid_d_delay)
        self.delta_p = self.cost_d = self.penalty = 0.0

    def update(self, jc):
        c = self.c
        delta = jc - c.cost_limit
        self.pid_i = max(0.0, self.pid_i + delta * c.pid_ki)
        if c.diff_norm:
            self.pid_i = max(0.0, min(1.0, self.pid_i))
        self.delta_p = self.delta_p * c.pid_delta_p_ema_alpha + (1 - c.pid_delta_p_ema_alpha) * delta
        self.cost_d = self.cost_d * c.pid_delta_d_ema_alpha + (1 - c.pid_delta_d_ema_alpha) * jc
        pid_d = max(0.0, self.cost_d - self.ds[0])
        o = c.pid_kp * self.delta_p + self.pid_i + c.pid_kd * pid_d
        self.penalty = max(0.0, o)
        if c.diff_norm:
            self.penalty = min(1.0, self.penalty)
        if not (c.diff_norm or c.sum_norm):
            self.penalty = min(self.penalty, c.penalty_max)
        self.ds.append(self.cost_d)
        return self.penalty


def test_pid_hand_worked_steps():
    c = _pid_cfg()  # kp 0.1, ki 0.01, kd 0.01, delay 10, alphas 0.95, init 0.001, d = 80
    s = lg.pid_init(c)
    assert float(s.multiplier) == 0.0 and float(s.pid_i) == pytest.approx(0.001)
    # Jc = 100: I = 0.001 + 0.2, P = 0.05 * 20 = 1, D_cost = 5, d = 5 - 0
    s = lg.pid_update(s, 100.0, c)
    assert float(s.multiplier) == pytest.approx(0.1 * 1.0 + 0.201 + 0.01 * 5.0, rel=1e-6)
    # Jc = 100: I = 0.401, P = 1.95, D_cost = 9.75, delayed value still 0
    s = lg.pid_update(s, 100.0, c)
    assert float(s.multiplier) == pytest.approx(0.195 + 0.401 + 0.0975, rel=1e-6)


def test_pid_derivative_delay_and_floor():
    c = _pid_cfg(pid_d_delay="1")
    s = lg.pid_update(lg.pid_init(c), 100.0, c)
    s = lg.pid_update(s, 100.0, c)  # d = 9.75 - 5
    assert float(s.multiplier) == pytest.approx(0.195 + 0.401 + 0.01 * 4.75, rel=1e-6)
    # Jc = 0: I = max(0, 0.401 - 0.8) = 0, P = 1.8525 - 4 < 0, D falls: lambda = max(0, .) = 0
    s = lg.pid_update(s, 0.0, c)
    assert float(s.multiplier) == 0.0 and float(s.pid_i) == 0.0
    assert float(s.delta_p) == pytest.approx(0.95 * 1.95 - 4.0, rel=1e-6)


@pytest.mark.parametrize("sum_norm, diff_norm, delay", [(True, False, 10), (False, False, 3), (False, True, 2),
                                                        (True, True, 1)])
def test_pid_matches_reference_transcription(sum_norm, diff_norm, delay):
    c = _pid_cfg(sum_norm=str(sum_norm).lower(), diff_norm=str(diff_norm).lower(), pid_d_delay=str(delay),
                 penalty_max="0.7", pid_kp="0.5", pid_ki="0.02", pid_kd="0.3")
    ref, s = _RefPID(c), lg.pid_init(c)
    rng = np.random.default_rng(0)
    costs = np.concatenate([rng.uniform(80, 200, 15), rng.uniform(0, 60, 15), rng.uniform(50, 120, 10)])
    step = jax.jit(lambda st, jc: lg.pid_update(st, jc, c))
    for jc in costs:
        s = step(s, jnp.float32(jc))
        want = ref.update(float(np.float32(jc)))
        assert float(s.multiplier) == pytest.approx(want, rel=1e-5, abs=1e-6)
        assert float(s.pid_i) == pytest.approx(ref.pid_i, rel=1e-5, abs=1e-6)
    if not (sum_norm or diff_norm):
        assert float(s.multiplier) <= 0.7


def test_pid_nan_keeps_state():
    c = _pid_cfg()
    s = lg.pid_update(lg.pid_init(c), 100.0, c)
    s2 = lg.pid_update(s, jnp.nan, c)
    for a, b in zip(s2, s, strict=True):
        np.testing.assert_array_equal(a, b)
