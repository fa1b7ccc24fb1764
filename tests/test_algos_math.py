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
from exotherm.runconfig import load_config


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


# ----------------------------------------------------------------------------- conjugate gradient

from exotherm.algos import trust_region as tr  # noqa: E402


def _spd(n, seed, cond=20.0):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (q * np.linspace(1.0, cond, n)) @ q.T


def test_conjugate_gradient_matches_direct_solve():
    H = _spd(8, 0)
    b = np.random.default_rng(1).normal(size=8)
    Hj = jnp.asarray(H, jnp.float32)
    x = tr.conjugate_gradients(lambda v: Hj @ v, jnp.asarray(b, jnp.float32), num_steps=30)
    np.testing.assert_allclose(x, np.linalg.solve(H, b), rtol=1e-4, atol=1e-5)
    # OmniSafe's 15 iterations are plenty for a small well-conditioned system
    x15 = tr.conjugate_gradients(lambda v: Hj @ v, jnp.asarray(b, jnp.float32), num_steps=15)
    np.testing.assert_allclose(x15, np.linalg.solve(H, b), rtol=1e-3, atol=1e-4)
    # one step from x = 0 is the steepest-descent step alpha b, alpha = b.b / (b.Hb + 1e-6)
    x1 = tr.conjugate_gradients(lambda v: Hj @ v, jnp.asarray(b, jnp.float32), num_steps=1)
    np.testing.assert_allclose(x1, b * (b @ b) / (b @ H @ b + 1e-6), rtol=1e-5)
    # zero right-hand side: stops at once with x = 0
    np.testing.assert_array_equal(tr.conjugate_gradients(lambda v: Hj @ v, jnp.zeros(8), 15), np.zeros(8))


def test_fisher_vector_product_is_kl_hessian_plus_damping():
    from jax.flatten_util import ravel_pytree

    from exotherm.algos import networks as nets

    cfg = load_config("CPO", {"model_cfgs.actor.hidden_sizes": "[4]"})
    actor = nets.init_actor_critic(jax.random.PRNGKey(0), cfg.model_cfgs, 3, 2).actor
    actor["log_std"] = jnp.array([-0.4, 0.3], jnp.float32)
    theta0, unravel = ravel_pytree(actor)
    obs = jax.random.normal(jax.random.PRNGKey(1), (20, 3))
    m0, s0 = nets.actor_dist(actor, obs)

    def kl(theta):
        m, s = nets.actor_dist(unravel(theta), obs)
        return jnp.mean(tr.gaussian_kl_per_dim(m0, jnp.broadcast_to(s0, m.shape), m, jnp.broadcast_to(s, m.shape)))

    v = jax.random.normal(jax.random.PRNGKey(2), theta0.shape)
    fv = jax.jit(lambda t, u: tr.make_fvp(kl, t, damping=0.1)(u))(theta0, v)
    H = jax.jit(jax.hessian(kl))(theta0)
    np.testing.assert_allclose(fv, H @ v + 0.1 * v, rtol=1e-4, atol=1e-6)
    # the KL Hessian at theta_old is the Fisher matrix: J^T diag(1/sigma^2) J / (N A) for the mean
    # plus 2 / A on each log-std, which make_gaussian_fvp (used by the updates) computes directly
    assert np.all(np.linalg.eigvalsh(np.asarray(H, np.float64)) > -1e-6)
    mask = ravel_pytree(jax.tree_util.tree_map(jnp.zeros_like, actor) | {"log_std": jnp.ones(2)})[0]
    gn = jax.jit(lambda t, u: tr.make_gaussian_fvp(lambda th: nets.actor_dist(unravel(th), obs)[0], s0, mask, t,
                                                   0.1)(u))(theta0, v)
    np.testing.assert_allclose(gn, H @ v + 0.1 * v, rtol=1e-4, atol=1e-6)


# ----------------------------------------------------------------------------- CPO / PCPO steps


def _solve_qp(objective, grad, cons):
    from scipy.optimize import minimize

    n = len(cons[0]["x0"])
    best = None
    for start in cons[0]["starts"]:
        res = minimize(objective, start, jac=grad, method="SLSQP",
                       constraints=[{k: v for k, v in c.items() if k in ("type", "fun", "jac")} for c in cons],
                       options={"ftol": 1e-14, "maxiter": 500})
        if res.success and (best is None or res.fun < best.fun):
            best = res
    assert best is not None
    assert len(best.x) == n
    return best.x


def _cpo_reference(g, b, H, c, delta):
    """argmax g.d s.t. d.Hd / 2 <= delta, b.d + c <= 0 (SLSQP); None if infeasible."""
    Hinv_b = np.linalg.solve(H, b)
    s = b @ Hinv_b
    if c > 0 and c**2 / s > 2 * delta:  # the closest feasible point lies outside the trust region
        return None
    starts = [np.zeros_like(g), -np.sqrt(2 * delta / s) * Hinv_b * 0.99]
    cons = [
        {"type": "ineq", "fun": lambda d: delta - 0.5 * d @ H @ d, "jac": lambda d: -(H @ d),
         "x0": g, "starts": starts},
        {"type": "ineq", "fun": lambda d: -(b @ d + c), "jac": lambda d: -b},
    ]
    return _solve_qp(lambda d: -(g @ d), lambda d: -g, cons)


def _setup(seed, n=5):
    H = _spd(n, seed, cond=5.0)
    rng = np.random.default_rng(seed + 100)
    g, b = rng.normal(size=n), rng.normal(size=n)
    return H, g, b


def _quad(H, g, b):
    Hj = jnp.asarray(H, jnp.float32)

    def fvp(v):
        return Hj @ v

    return tr.quadratic(jnp.asarray(g, jnp.float32), jnp.asarray(b, jnp.float32), fvp, cg_iters=40), fvp


def _omnisafe_cpo_np(g, b, H, c, delta):
    """A float64 NumPy transcription of OmniSafe 0.5.0's CPO._determine_case and _step_direction."""
    x, p = np.linalg.solve(H, g), np.linalg.solve(H, b)
    q, r, s = g @ x, g @ p, b @ p
    if b @ b <= 1e-6 and c < 0:
        case, A, B = 4, 0.0, 0.0
    else:
        A, B = q - r**2 / (s + 1e-8), 2 * delta - c**2 / (s + 1e-8)
        case = 3 if (c < 0 and B < 0) else 2 if (c < 0 <= B) else 1 if (c >= 0 and B >= 0) else 0
    if case in (3, 4):
        return case, np.sqrt(2 * delta / (q + 1e-8)) * x
    if case == 0:
        return case, -np.sqrt(2 * delta / (s + 1e-8)) * p
    clamp = lambda v, lo, hi: min(max(v, lo), hi)  # noqa: E731  (torch.clamp: hi wins)
    la, lb = np.sqrt(A / B) if A / B >= 0 else np.nan, np.sqrt(q / (2 * delta))
    rc = r / (c + 1e-8)
    if c < 0:
        la_s, lb_s = clamp(la, 0.0, rc), clamp(lb, rc, np.inf)
    else:
        la_s, lb_s = clamp(la, rc, np.inf), clamp(lb, 0.0, rc)
    f_a = -0.5 * (A / (la_s + 1e-8) + B * la_s) - r * c / (s + 1e-8)
    f_b = -0.5 * (q / (lb_s + 1e-8) + 2 * delta * lb_s)
    lam = la_s if f_a >= f_b else lb_s
    nu = max(lam * c - r, 0.0) / (s + 1e-8)
    return case, (x - nu * p) / (lam + 1e-8)


def _cpo_paper(g, b, H, c, delta):
    """Achiam et al.'s closed-form dual solution (ascent convention, empty intervals handled)."""
    x, p = np.linalg.solve(H, g), np.linalg.solve(H, b)
    q, r, s = g @ x, g @ p, b @ p
    A, B = q - r**2 / s, 2 * delta - c**2 / s
    la, lb = np.sqrt(A / B), np.sqrt(q / (2 * delta))
    mid = -r / c  # boundary between nu > 0 and nu = 0
    if mid > 0:
        la, lb = (min(la, mid), max(lb, mid)) if c < 0 else (max(la, mid), min(lb, mid))
        f_a = -0.5 * (A / la + B * la) + r * c / s
        f_b = -0.5 * (q / lb + 2 * delta * lb)
        lam = la if f_a >= f_b else lb
    else:
        lam = lb if c < 0 else la
    nu = max(0.0, lam * c + r) / s
    return (x - nu * p) / lam


def _case_c(case, H, b, delta):
    s = b @ np.linalg.solve(H, b)
    boundary = np.sqrt(2 * delta * s)  # |c| where B = 2 delta - c^2 / s changes sign
    return {0: 3.0 * boundary, 1: 0.5 * boundary, 2: -0.5 * boundary, 3: -3.0 * boundary}[case]


def _jax_cpo(g, b, H, c, delta):
    quad, _ = _quad(H, g, b)
    d, info = tr.cpo_direction(jnp.asarray(g, jnp.float32), jnp.asarray(b, jnp.float32), jnp.float32(c), quad,
                               delta)
    return int(info["Misc/OptimCase"]), np.asarray(d, np.float64), info


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("case", [0, 1, 2, 3, 4])
def test_cpo_step_is_omnisafes_closed_form(seed, case):
    delta = 0.01
    H, g, b = _setup(seed)
    if case == 4:
        b = np.zeros_like(b)
    c = -1.0 if case == 4 else _case_c(case, H, b, delta)
    got_case, d, _ = _jax_cpo(g, b, H, c, delta)
    want_case, want = _omnisafe_cpo_np(g, b, H, c, delta)
    assert got_case == want_case == case
    np.testing.assert_allclose(d, want, rtol=2e-3, atol=2e-4 * np.linalg.norm(want))


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("case", [0, 3, 4])
def test_cpo_trpo_and_recovery_steps_solve_the_qp(seed, case):
    """Cases 3/4: argmax g.d in the trust region (constraint inactive); case 0 (infeasible): argmin b.d."""
    delta = 0.01
    H, g, b = _setup(seed)
    if case == 4:
        b = np.zeros_like(b)
    c = -1.0 if case == 4 else _case_c(case, H, b, delta)
    _, d, _ = _jax_cpo(g, b, H, c, delta)
    Hinv_g, Hinv_b = np.linalg.solve(H, g), np.linalg.solve(H, b)
    if case == 0:
        assert _cpo_reference(g, b, H, c, delta) is None  # no feasible point in the trust region
        want = -np.sqrt(2 * delta / (b @ Hinv_b)) * Hinv_b
    else:
        want = np.sqrt(2 * delta / (g @ Hinv_g)) * Hinv_g
        if case == 3:
            np.testing.assert_allclose(want, _cpo_reference(g, b, H, c, delta), rtol=1e-3, atol=1e-5)
    np.testing.assert_allclose(d, want, rtol=2e-3, atol=2e-4 * np.linalg.norm(want))
    assert 0.5 * d @ H @ d == pytest.approx(delta, rel=5e-3)  # on the trust-region boundary


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("case", [1, 2])
def test_cpo_dual_cases_paper_closed_form_is_the_qp_optimum(seed, case):
    """Cases 1/2 (constraint cuts the trust region): Achiam's closed form solves the QP exactly."""
    delta = 0.01
    H, g, b = _setup(seed)
    c = _case_c(case, H, b, delta)
    qp = _cpo_reference(g, b, H, c, delta)
    np.testing.assert_allclose(_cpo_paper(g, b, H, c, delta), qp, rtol=1e-4, atol=1e-6)
    if case == 1:  # infeasible start, recovery: the optimum satisfies the linearised constraint
        assert b @ qp + c <= 1e-6


def test_cpo_dual_cases_omnisafe_differs_from_the_qp():
    """OmniSafe 0.5.0 evaluates Achiam's formulas (written for the descent gradient) with the ascent
    gradient, i.e. with the sign of r = g.F^-1 b flipped, and without the empty-interval branch
    (docs/algorithms.md); exotherm follows OmniSafe.  Pin that this differs from the QP optimum."""
    delta, agree = 0.01, {}
    for seed in range(6):
        H, g, b = _setup(seed)
        for case in (1, 2):
            c = _case_c(case, H, b, delta)
            _, d, _ = _jax_cpo(g, b, H, c, delta)
            qp = _cpo_reference(g, b, H, c, delta)
            if np.allclose(d, qp, rtol=1e-2, atol=1e-3):
                agree[seed, case] = (b @ d + c, b @ qp + c)
    # 11 of the 12 draws differ; the one that agrees is a draw where both steps leave the linearised
    # constraint inactive (b.d + c = -0.149 for both): the trust-region step, whatever r's sign
    assert list(agree) == [(3, 2)], agree
    np.testing.assert_allclose(agree[3, 2], (-0.1489, -0.1489), atol=1e-3)


def _pcpo_paper(g, b, H, c, delta):
    """The PCPO paper's closed form (KL projection): the step of eq. 6 after the reward step."""
    Hinv_g, Hinv_b = np.linalg.solve(H, g), np.linalg.solve(H, b)
    q, r, s = g @ Hinv_g, g @ Hinv_b, b @ Hinv_b
    return np.sqrt(2 * delta / q) * Hinv_g - max(0.0, (np.sqrt(2 * delta / q) * r + c) / s) * Hinv_b


@pytest.mark.parametrize("c", [-5.0, -0.05, 0.0, 0.05, 5.0])
def test_pcpo_step_matches_projection_when_fisher_is_identity(c):
    """With F = I, OmniSafe's F x equals the paper's F^-1 g: the step is the projection of eq. 6."""
    from scipy.optimize import minimize

    delta = 0.01
    rng = np.random.default_rng(5)
    g, b = rng.normal(size=5), rng.normal(size=5)
    H = np.eye(5)
    quad, fvp = _quad(H, g, b)
    d, _ = tr.pcpo_direction(jnp.asarray(g, jnp.float32), jnp.asarray(b, jnp.float32), jnp.float32(c), quad,
                             delta, fvp)
    d = np.asarray(d, np.float64)
    # reward step, then min |d - d_r|^2 / 2 (H = I) s.t. b.d + c <= 0, solved numerically
    d_r = np.sqrt(2 * delta / (g @ g)) * g
    res = minimize(lambda x: 0.5 * (x - d_r) @ (x - d_r), d_r, jac=lambda x: x - d_r, method="SLSQP",
                   constraints=[{"type": "ineq", "fun": lambda x: -(b @ x + c), "jac": lambda x: -b}],
                   options={"ftol": 1e-14})
    np.testing.assert_allclose(d, res.x, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(d, _pcpo_paper(g, b, H, c, delta), rtol=1e-4, atol=1e-5)
    infeasible_after_reward_step = b @ d_r + c > 0
    if infeasible_after_reward_step:  # projected onto the constraint boundary
        assert b @ d + c == pytest.approx(0.0, abs=1e-4)
    else:
        np.testing.assert_allclose(d, d_r, rtol=1e-5)


@pytest.mark.parametrize("c", [-0.05, 0.05, 2.0])
def test_pcpo_step_is_omnisafes_formula(c):
    """General F: OmniSafe's step sqrt(2 delta / q) F x - max(0, (sqrt(2 delta / q) r + c) / s) F^-1 b (F x ~ g)."""
    delta = 0.01
    H, g, b = _setup(4)
    quad, fvp = _quad(H, g, b)
    d, _ = tr.pcpo_direction(jnp.asarray(g, jnp.float32), jnp.asarray(b, jnp.float32), jnp.float32(c), quad,
                             delta, fvp)
    Hinv_g, Hinv_b = np.linalg.solve(H, g), np.linalg.solve(H, b)
    q, r, s = g @ Hinv_g, g @ Hinv_b, b @ Hinv_b
    want = np.sqrt(2 * delta / q) * g - max(0.0, (np.sqrt(2 * delta / q) * r + c) / s) * Hinv_b
    np.testing.assert_allclose(np.asarray(d), want, rtol=1e-3, atol=1e-4)
    assert not np.allclose(want, _pcpo_paper(g, b, H, c, delta), rtol=1e-2)  # the documented difference


# ----------------------------------------------------------------------------- line search


def _ev(kl_scale=1.0, loss_r_slope=-1.0, loss_c_slope=0.0, kl_inf_above=None, invalid_above=None):
    def evaluate(theta):
        t = theta[0]
        kl = kl_scale * t**2
        if kl_inf_above is not None:
            kl = jnp.where(t > kl_inf_above, jnp.inf, kl)
        valid = jnp.asarray(True) if invalid_above is None else t <= invalid_above
        return tr.Evaluation(loss_r_slope * t, loss_c_slope * t, kl, valid)

    return evaluate


def _search(evaluate, c=-1.0, case=3, target_kl=0.01, steps=20):
    theta0, direction = jnp.zeros(1), jnp.ones(1)
    step, acc, kl = tr.cpo_line_search(evaluate, theta0, direction, jnp.float32(c), jnp.int32(case), target_kl,
                                       jnp.float32(0.0), jnp.float32(0.0), steps)
    return float(step[0]), int(acc), float(kl)


def test_line_search_backtracks_to_the_kl_bound():
    # kl(frac) = 4 * target * frac^2: accepted at the first 0.8^k with 0.64^k <= 1/4, k = 4 (5th candidate)
    step, acc, kl = _search(_ev(kl_scale=0.04))
    assert acc == 5 and step == pytest.approx(0.8**4, rel=1e-6) and kl == pytest.approx(0.04 * 0.8**8, rel=1e-5)
    # the full step passes at once
    assert _search(_ev(kl_scale=0.001))[:2] == (pytest.approx(1.0), 1)


def test_line_search_checks():
    # reward got worse: rejected only when optim_case > 1
    assert _search(_ev(kl_scale=0.001, loss_r_slope=1.0), case=2)[:2] == (0.0, 0)
    assert _search(_ev(kl_scale=0.001, loss_r_slope=1.0), case=1)[1] == 1
    # cost may rise by at most max(-c, 0): c = -0.5 allows +0.5, a rise of 2 frac needs frac <= 0.25
    step, acc, _ = _search(_ev(kl_scale=0.001, loss_c_slope=2.0), c=-0.5)
    assert acc == 8 and step == pytest.approx(0.8**7, rel=1e-6)  # 0.8^7 = 0.21 <= 0.25 < 0.8^6
    # infeasible (c > 0): the cost surrogate must not rise at all
    assert _search(_ev(kl_scale=0.001, loss_c_slope=2.0), c=0.5)[:2] == (0.0, 0)
    # nothing acceptable within total_steps: zero step
    assert _search(_ev(kl_scale=1e6), steps=15)[:2] == (0.0, 0)


def test_line_search_nonfinite_kl_does_not_shrink_and_invalid_does():
    # KL inf at the full step: OmniSafe's `continue` keeps frac, so it never gets past it
    assert _search(_ev(kl_scale=0.001, kl_inf_above=0.9))[:2] == (0.0, 0)
    # an invalid distribution (torch raises ValueError) shrinks frac: accepted at 0.8^1 here
    step, acc, _ = _search(_ev(kl_scale=0.001, invalid_above=0.9))
    assert acc == 2 and step == pytest.approx(0.8)


# ----------------------------------------------------------------------------- FOCOPS and P3O losses


def test_focops_loss_fixed_arrays():
    from exotherm.algos.focops import focops_loss

    mean = np.array([[0.1], [0.5], [-0.3], [0.0]], np.float32)
    old_mean = np.array([[0.0], [0.0], [-0.3], [0.2]], np.float32)
    std, old_std = np.array([0.9], np.float32), np.array([1.0], np.float32)
    act = np.array([[0.2], [0.4], [-1.0], [0.3]], np.float32)
    logp_old = np.array([-1.0, -1.2, -0.9, -1.1], np.float32)
    adv = np.array([1.0, -0.5, 2.0, 0.3], np.float32)
    w = np.ones(4, np.float32)
    lam, eta = 1.5, 0.02
    # by hand, as torch evaluates it: kl (B, 1), ratio * adv (B,), broadcast to (B, B)
    logp = -0.5 * ((act[:, 0] - mean[:, 0]) / std[0]) ** 2 - np.log(std[0]) - 0.5 * np.log(2 * np.pi)
    ratio = np.exp(logp - logp_old)
    kl = (np.log(old_std[0] / std[0]) + (std[0] ** 2 + (mean[:, 0] - old_mean[:, 0]) ** 2) / (2 * old_std[0] ** 2)
          - 0.5)[:, None]
    mat = (kl - (1 / lam) * ratio * adv) * (kl <= eta)
    want = mat.mean()
    ent = 0.5 + 0.5 * np.log(2 * np.pi) + np.log(std[0])
    got, entropy, r = focops_loss(mean, std, old_mean, old_std, act, logp_old, adv, w, lam, eta, 0.01)
    assert (kl[:, 0] <= eta).sum() == 2  # the test keeps two of the four samples
    assert float(got) == pytest.approx(want - 0.01 * ent, rel=1e-5, abs=1e-7)
    assert float(entropy) == pytest.approx(ent, rel=1e-6) and float(r) == pytest.approx(ratio.mean(), rel=1e-6)
    # padding rows (weight 0) do not count
    pad = lambda x: np.concatenate([x, x[:1]])  # noqa: E731
    got_p, _, _ = focops_loss(pad(mean), std, pad(old_mean), old_std, pad(act), pad(logp_old), pad(adv),
                              np.array([1, 1, 1, 1, 0], np.float32), lam, eta, 0.01)
    assert float(got_p) == pytest.approx(float(got), rel=1e-6)
    # the gradient of the kept kl terms only (the indicator is detached)
    g = jax.jit(jax.grad(lambda m: focops_loss(m, std, old_mean, old_std, act, logp_old, adv, w, lam, eta)[0]))(
        jnp.asarray(mean))
    assert np.all(np.isfinite(np.asarray(g)))


def test_p3o_cost_loss_fixed_arrays():
    from exotherm.algos.p3o import p3o_cost_loss

    ratio = np.array([1.1, 0.9, 1.0, 1.2], np.float32)
    adv_c = np.array([0.5, -1.0, 2.0, -0.2], np.float32)
    w = np.ones(4, np.float32)
    surr = (ratio * adv_c).mean()  # (0.55 - 0.9 + 2.0 - 0.24) / 4 = 0.3525
    assert surr == pytest.approx(0.3525)
    # Jc - d = 10: penalty kappa * (0.3525 + 10)
    assert float(p3o_cost_loss(ratio, adv_c, w, 90.0, 80.0, 20.0)) == pytest.approx(20.0 * 10.3525, rel=1e-6)
    # Jc - d = -10: the ReLU is off, no penalty
    assert float(p3o_cost_loss(ratio, adv_c, w, 70.0, 80.0, 20.0)) == 0.0
    # Jc - d = -0.2: the surrogate tips it over, 20 * 0.1525
    assert float(p3o_cost_loss(ratio, adv_c, w, 79.8, 80.0, 20.0)) == pytest.approx(20 * 0.1525, rel=1e-4)
    assert float(p3o_cost_loss(ratio, adv_c, w, jnp.nan, 80.0, 20.0)) == 0.0


def test_p3o_total_loss_is_ppo_clip_plus_penalty():
    from exotherm.algos import common, p3o

    cfg = load_config("P3O")
    params = p3o.init(jax.random.PRNGKey(0), cfg, 3, 1).params
    rng = np.random.default_rng(0)
    n = 6
    obs = rng.normal(size=(n, 3)).astype(np.float32)
    act = rng.normal(size=(n, 1)).astype(np.float32)
    logp_old = np.asarray(common.log_prob(params.actor, obs, act, cfg)[0]) + rng.normal(0, 0.3, n).astype(np.float32)
    adv_r, adv_c = rng.normal(size=n).astype(np.float32), rng.normal(size=n).astype(np.float32)
    mb = common.Minibatch(obs, act, logp_old, adv_r, adv_c, adv_r, adv_c, np.ones(n, np.float32))
    loss, _ = p3o.actor_loss(params.actor, mb, (cfg, jnp.float32(81.0)))
    ratio = np.exp(np.asarray(common.log_prob(params.actor, obs, act, cfg)[0]) - logp_old)
    clip = np.clip(ratio, 0.85, 1.15)
    want = -np.minimum(ratio * adv_r, clip * adv_r).mean() + 20.0 * max(0.0, (ratio * adv_c).mean() + 1.0)
    assert float(loss) == pytest.approx(want, rel=1e-5)


@pytest.mark.slow
def test_second_order_actor_step_vmaps_per_seed():
    """Seeds are a vmap axis: the data-dependent while loops (CG, line search) must give each
    seed exactly its own result."""
    from exotherm.algos import common
    from exotherm.algos import networks as nets

    cfg = load_config("PCPO")
    n = 200
    actor = nets.init_actor_critic(jax.random.PRNGKey(0), cfg.model_cfgs, 3, 1).actor
    ks = jax.random.split(jax.random.PRNGKey(1), 4)
    obs = jax.random.normal(ks[0], (n, 3))
    mean, std = nets.actor_dist(actor, obs)
    act = mean + std * jax.random.normal(ks[1], (n, 1))

    def batch(jc, k):
        adv_c = jax.random.normal(k, (n,))
        z = jnp.zeros(n)
        return common.Batch(obs, act, nets.gaussian_log_prob(mean, std, act), jax.random.normal(ks[2], (n,)),
                            adv_c - adv_c.mean(), z, z, z, jnp.float32(0), jnp.float32(jc), jnp.float32(300),
                            jnp.int32(0))

    b1, b2 = batch(60.0, ks[3]), batch(2000.0, ks[2])
    step = jax.jit(lambda a, b: tr.actor_step(a, b, cfg, "pcpo"))
    both = jax.jit(jax.vmap(lambda a, b: tr.actor_step(a, b, cfg, "pcpo")))
    stacked = jax.tree_util.tree_map(lambda x, y: jnp.stack([x, y]), b1, b2)
    actors = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), actor)
    new_v, m_v = both(actors, stacked)
    for i, b in enumerate((b1, b2)):
        new_i, m_i = step(actor, b)
        assert float(m_v["Misc/AcceptanceStep"][i]) == float(m_i["Misc/AcceptanceStep"])
        for x, y in zip(jax.tree_util.tree_leaves(new_v), jax.tree_util.tree_leaves(new_i), strict=True):
            np.testing.assert_allclose(x[i], y, rtol=1e-5, atol=1e-6)


# FOCOPS in the fast suite (its loss takes the old actor as context); P3O and CPPO-PID in the slow tier:
# ~8 s of compilation each on a cold JAX cache, the same fused machinery (tests/test_engine.py: PPO-Lag)
@pytest.mark.parametrize("algo", ["FOCOPS", pytest.param("P3O", marks=pytest.mark.slow),
                                  pytest.param("CPPOPID", marks=pytest.mark.slow)])
def test_first_order_updates_fused_equal_generic(algo):
    """The stacked actor+critics update (fused_update) computes the generic minibatch_update's update."""
    from exotherm.algos import common, fused_update, registry

    mod = registry.get(algo)
    cfg = load_config(algo, {"algo_cfgs.steps_per_epoch": "300", "algo_cfgs.update_iters": "3",
                             "algo_cfgs.kl_early_stop": "false"})
    st = mod.init(jax.random.PRNGKey(0), cfg, 3, 1)
    ks = jax.random.split(jax.random.PRNGKey(1), 9)
    n = 300  # 2 full minibatches + one of 44 rows
    batch = common.Batch(jax.random.normal(ks[0], (n, 3)), jax.random.normal(ks[1], (n, 1)),
                         jax.random.normal(ks[2], (n,)) - 1.4, *(jax.random.normal(ks[3 + i], (n,)) for i in range(5)),
                         jnp.float32(150.0), jnp.float32(150.0), jnp.float32(150.0), jnp.int32(3))
    ctx = {"FOCOPS": (cfg, jnp.float32(0.4), st.params.actor), "P3O": (cfg, jnp.float32(79.0)),
           "CPPOPID": (cfg, jnp.float32(0.3))}[algo]

    assert fused_update.can_fuse(mod.actor_loss, cfg, True, 1)

    def run(update):
        return jax.jit(lambda s: update(jax.random.PRNGKey(2), s, batch, cfg, mod.actor_loss, ctx=ctx))(st)

    (s1, m1), (s2, m2) = run(fused_update.minibatch_update), run(common.minibatch_update)
    for x, y in zip(jax.tree_util.tree_leaves(s1), jax.tree_util.tree_leaves(s2), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)
    for k in m1:
        np.testing.assert_allclose(m1[k], m2[k], rtol=1e-5, atol=1e-6, err_msg=k)
