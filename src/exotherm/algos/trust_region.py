"""Trust-region machinery of OmniSafe 0.5.0's second-order family (NaturalPG -> TRPO -> CPO -> PCPO).

Sources: ``omnisafe/utils/math.py`` (``conjugate_gradients``),
``omnisafe/algorithms/on_policy/base/natural_pg.py`` (``_fvp``, the update order),
``base/trpo.py``, ``second_order/cpo.py`` (``_determine_case``, ``_step_direction``,
``_cpo_search_step``, ``_loss_pi_cost``) and ``second_order/pcpo.py``.

One epoch of CPO/PCPO (:func:`second_order_update`):

1. On the whole batch, with theta the flattened actor parameters,
   ``L_r(theta) = -mean(ratio * A_r)`` (``PolicyGradient._loss_pi``: no clip) and
   ``L_c(theta) = mean(ratio * A_c)`` (``CPO._loss_pi_cost``); ``g = -grad L_r``,
   ``b = grad L_c``.
2. Fisher-vector products ``Fv = d/dtheta (grad KL . v) + cg_damping v`` with
   ``KL = mean over observations and action dimensions of KL(pi_old || pi_theta)`` on
   ``obs[::fvp_sample_freq]``, evaluated at theta_old.
3. ``x = CG(F, g)``, ``p = CG(F, b)`` (``cg_iters`` steps each); ``q = x.Fx``,
   ``r = g.p``, ``s = b.p``; ``c = Jc - cost_limit`` with Jc the windowed mean EpCost.
4. The step direction (CPO: :func:`cpo_direction`; PCPO: :func:`pcpo_direction`).
5. The backtracking line search :func:`cpo_line_search` (decay 0.8; CPO 20 steps, PCPO 200);
   ``algo_cfgs.line_search_mode = "corrected"`` makes a non-finite KL a rejected trial
   (the step fraction decays) instead of OmniSafe's repeat of the same trial.
6. The critics take ``update_iters`` passes of minibatch steps (after the actor step).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from exotherm.algos import common
from exotherm.algos import networks as nets

Array = Any

LINE_SEARCH_DECAY = 0.8

#: Extra progress.csv columns of CPO and PCPO (OmniSafe's ``Misc/*`` keys).
COLUMNS = (
    "Misc/AcceptanceStep", "Misc/Alpha", "Misc/FinalStepNorm", "Misc/xHx", "Misc/H_inv_g",
    "Misc/gradient_norm", "Misc/cost_gradient_norm", "Misc/Lambda_star", "Misc/Nu_star",
    "Misc/OptimCase", "Misc/A", "Misc/B", "Misc/q", "Misc/r", "Misc/s",
)


# ----------------------------------------------------------------------------- linear algebra


def conjugate_gradients(fvp: Callable[[Array], Array], b: Array, num_steps: int,
                        residual_tol: float = 1e-10, eps: float = 1e-6) -> Array:
    """OmniSafe's ``conjugate_gradients``: solve ``F x = b`` from x = 0 in at most ``num_steps`` steps.

    ``alpha = r.r / (p.Fp + eps)``, ``mu = r'.r' / (r.r + eps)``; stops early once
    ``|r| < residual_tol``.
    """
    x0 = jnp.zeros_like(b)
    r0 = b  # b - F(0)
    rdotr0 = jnp.dot(r0, r0)

    def cond(c):
        i, _, _, _, _, done = c
        return (i < num_steps) & ~done

    def body(c):
        i, x, r, p, rdotr, _ = c
        z = fvp(p)
        alpha = rdotr / (jnp.dot(p, z) + eps)
        x = x + alpha * p
        r = r - alpha * z
        new_rdotr = jnp.dot(r, r)
        done = jnp.sqrt(new_rdotr) < residual_tol
        mu = new_rdotr / (rdotr + eps)
        p = jnp.where(done, p, r + mu * p)
        rdotr = jnp.where(done, rdotr, new_rdotr)
        return i + 1, x, r, p, rdotr, done

    init = (jnp.int32(0), x0, r0, r0, rdotr0, jnp.asarray(False))
    return jax.lax.while_loop(cond, body, init)[1]


def gaussian_kl_per_dim(mean_p: Array, std_p: Array, mean_q: Array, std_q: Array) -> Array:
    """torch's ``kl_divergence(Normal(p), Normal(q))``, element-wise (not summed over action dims)."""
    var_ratio = (std_p / std_q) ** 2
    t1 = ((mean_p - mean_q) / std_q) ** 2
    return 0.5 * (var_ratio + t1 - 1.0 - jnp.log(var_ratio))


def make_fvp(kl_fn: Callable[[Array], Array], theta: Array, damping: float) -> Callable[[Array], Array]:
    """``v -> (Hessian of kl_fn at theta) v + damping v`` (forward-over-reverse, linearised once)."""
    _, hvp = jax.linearize(jax.grad(kl_fn), theta)
    return lambda v: hvp(v) + damping * v


def make_gaussian_fvp(mean_fn: Callable[[Array], Array], std: Array, log_std_mask: Array, theta: Array,
                      damping: float) -> Callable[[Array], Array]:
    """The same product for a Gaussian policy with a state-independent std, in closed form.

    At theta_old the Hessian of ``mean over (N, A) of KL(pi_old || pi_theta)`` is the Fisher
    matrix ``J^T diag(1 / sigma^2) J / (N A)`` on the mean network (the terms with second
    derivatives of the network vanish because dKL/dmu = 0 there), ``2 / A`` on each log-std
    and 0 across.  ``mean_fn(theta) -> (N, A)``; ``log_std_mask`` is 1 on the log-std entries
    of the flat parameter vector.  One forward (J v) and one backward (J^T u) pass per
    product instead of the double backward of :func:`make_fvp`; same numbers up to rounding.
    """
    mu, jvp = jax.linearize(mean_fn, theta)
    vjp = jax.linear_transpose(jvp, theta)
    n_el = mu.size
    act_dim = mu.shape[-1]
    inv_var = 1.0 / (std * std)

    def fvp(v):
        (jtu,) = vjp(jvp(v) * inv_var / n_el)
        return jtu + (2.0 / act_dim) * log_std_mask * v + damping * v

    return fvp


# ----------------------------------------------------------------------------- step directions


class Quadratic(NamedTuple):
    """The quantities of the local quadratic model, as OmniSafe names them."""

    x: Array  # F^-1 g
    p: Array  # F^-1 b
    xHx: Array  # x.Fx (= q)
    q: Array
    r: Array  # g.F^-1 b
    s: Array  # b.F^-1 b


def quadratic(g: Array, b: Array, fvp: Callable[[Array], Array], cg_iters: int) -> Quadratic:
    x = conjugate_gradients(fvp, g, cg_iters)
    xHx = jnp.dot(x, fvp(x))
    p = conjugate_gradients(fvp, b, cg_iters)
    return Quadratic(x=x, p=p, xHx=xHx, q=xHx, r=jnp.dot(g, p), s=jnp.dot(b, p))


def cpo_case(b: Array, c: Array, quad: Quadratic, target_kl: float) -> tuple[Array, Array, Array]:
    """``CPO._determine_case``: (optim_case, A, B).

    4: cost gradient ~ 0 and feasible (TRPO step); 3: feasible and the whole trust region
    is feasible (TRPO step); 2: feasible, the constraint cuts the trust region;
    1: infeasible, but part of the trust region is feasible (recovery); 0: infeasible and
    no feasible point in the trust region (pure cost decrease).
    """
    q, r, s = quad.q, quad.r, quad.s
    A = q - r**2 / (s + 1e-8)
    B = 2.0 * target_kl - c**2 / (s + 1e-8)
    case4 = (jnp.dot(b, b) <= 1e-6) & (c < 0)
    case = jnp.where((c < 0) & (B < 0), 3,
                     jnp.where((c < 0) & (B >= 0), 2,
                               jnp.where((c >= 0) & (B >= 0), 1, 0)))
    case = jnp.where(case4, 4, case).astype(jnp.int32)
    A = jnp.where(case4, 0.0, A)
    B = jnp.where(case4, 0.0, B)
    return case, A, B


def _clamp(v: Array, lo: Array, hi: Array) -> Array:
    """torch.clamp(v, lo, hi): max(lo, .) then min(hi, .), so hi wins when lo > hi; NaN stays NaN."""
    return jnp.minimum(jnp.maximum(v, lo), hi)


def cpo_direction(g: Array, b: Array, c: Array, quad: Quadratic, target_kl: float) -> tuple[Array, dict]:
    """``CPO._determine_case`` + ``CPO._step_direction``: the step of the CPO dual solution."""
    x, p, q, r, s = quad.x, quad.p, quad.q, quad.r, quad.s
    delta = target_kl
    case, A, B = cpo_case(b, c, quad, delta)
    # cases 3, 4: the TRPO step
    alpha = jnp.sqrt(2.0 * delta / (quad.xHx + 1e-8))
    d_trpo = alpha * x
    lam_trpo = 1.0 / (alpha + 1e-8)
    # cases 1, 2: the analytic dual solution
    lambda_a = jnp.sqrt(A / B)
    lambda_b = jnp.sqrt(q / (2.0 * delta))
    rc = r / (c + 1e-8)
    feasible = c < 0
    la_star = jnp.where(feasible, _clamp(lambda_a, 0.0, rc), _clamp(lambda_a, rc, jnp.inf))
    lb_star = jnp.where(feasible, _clamp(lambda_b, rc, jnp.inf), _clamp(lambda_b, 0.0, rc))

    def f_a(lam):
        return -0.5 * (A / (lam + 1e-8) + B * lam) - r * c / (s + 1e-8)

    def f_b(lam):
        return -0.5 * (q / (lam + 1e-8) + 2.0 * delta * lam)

    lam_dual = jnp.where(f_a(la_star) >= f_b(lb_star), la_star, lb_star)
    nu_dual = jnp.maximum(lam_dual * c - r, 0.0) / (s + 1e-8)
    d_dual = 1.0 / (lam_dual + 1e-8) * (x - nu_dual * p)
    # case 0: purely decrease the cost
    nu_0 = jnp.sqrt(2.0 * delta / (s + 1e-8))
    d_0 = -nu_0 * p

    trpo = (case == 3) | (case == 4)
    dual = (case == 1) | (case == 2)
    d = jnp.where(trpo, d_trpo, jnp.where(dual, d_dual, d_0))
    lam_star = jnp.where(trpo, lam_trpo, jnp.where(dual, lam_dual, 0.0))
    nu_star = jnp.where(trpo, 0.0, jnp.where(dual, nu_dual, nu_0))
    info = {"Misc/OptimCase": case, "Misc/A": A, "Misc/B": B, "Misc/Lambda_star": lam_star,
            "Misc/Nu_star": nu_star}
    return d, info


def pcpo_direction(g: Array, b: Array, c: Array, quad: Quadratic, target_kl: float,
                   fvp: Callable[[Array], Array]) -> tuple[Array, dict]:
    """``PCPO._update_actor``'s step: reward trust-region step, then projection on the linearised constraint.

    ``d = sqrt(2 delta / (q + 1e-8)) * F x - max(0, (sqrt(2 delta / q) r + c) / s) * p``.
    Note ``F x`` (OmniSafe's variable ``H_inv_g = self._fvp(x)``), which is ~g, where the
    PCPO paper has ``F^-1 g = x``; see docs/algorithms.md.
    """
    delta = target_kl
    Fx = fvp(quad.x)
    coef = jnp.maximum((jnp.sqrt(2.0 * delta / quad.q) * quad.r + c) / quad.s, 0.0)
    d = jnp.sqrt(2.0 * delta / (quad.q + 1e-8)) * Fx - coef * quad.p
    one = jnp.float32(1.0)
    info = {"Misc/OptimCase": jnp.int32(1), "Misc/A": one, "Misc/B": one, "Misc/Lambda_star": one,
            "Misc/Nu_star": one}
    return d, info


# ----------------------------------------------------------------------------- line search


class Evaluation(NamedTuple):
    loss_r: Array
    loss_c: Array
    kl: Array
    valid: Array  # False where torch.distributions.Normal would raise (NaN mean, std not > 0)


def cpo_line_search(evaluate: Callable[[Array], Evaluation], theta_old: Array, direction: Array, c: Array,
                    optim_case: Array, target_kl: float, loss_r_before: Array, loss_c_before: Array,
                    total_steps: int, decay: float = LINE_SEARCH_DECAY,
                    corrected: bool = False) -> tuple[Array, Array, Array]:
    """``CPO._cpo_search_step``: the first ``frac = decay**k`` that passes the checks.

    Candidate ``theta_old + frac * direction`` is rejected when (optim_case > 1 and the reward
    surrogate got worse), or the cost surrogate rose by more than ``max(-c, 0)``, or the mean
    KL(old || new) exceeds ``target_kl``; an invalid distribution shrinks frac and goes on; a
    non-finite KL goes on without shrinking it (as OmniSafe's ``continue``), unless
    ``corrected`` (``algo_cfgs.line_search_mode = "corrected"``): then a non-finite KL is a
    rejected trial like any other and frac decays.  Returns
    ``(step, acceptance_step, kl)``: ``step = frac * direction`` (0 if nothing passed),
    ``acceptance_step`` the 1-based index of the accepted candidate (0 if none) and the KL of
    the last valid candidate (OmniSafe's ``Train/KL`` store).
    """

    # A valid candidate with a non-finite KL leaves frac unchanged, so every later iteration
    # would evaluate the same candidate with the same outcome: stop there ("stuck"), which
    # returns exactly what running the remaining iterations would.
    def cond(carry):
        i, _, accepted, stuck, _ = carry
        return (i < total_steps) & ~accepted & ~stuck

    def body(carry):
        i, frac, _, _, kl_last = carry
        ev = evaluate(theta_old + frac * direction)
        kl_finite = jnp.isfinite(ev.kl)
        reward_worse = (optim_case > 1) & ((loss_r_before - ev.loss_r) < 0)
        cost_worse = (ev.loss_c - loss_c_before) > jnp.maximum(-c, 0.0)
        too_far = ev.kl > target_kl
        accept = ev.valid & kl_finite & ~reward_worse & ~cost_worse & ~too_far
        if corrected:
            shrink = ~accept
            stuck = jnp.asarray(False)
        else:
            shrink = ~accept & (~ev.valid | kl_finite)
            stuck = ev.valid & ~kl_finite
        frac = jnp.where(shrink, frac * decay, frac)
        kl_last = jnp.where(ev.valid, ev.kl, kl_last)
        return i + 1, frac, accept, stuck, kl_last

    f32 = jnp.float32
    init = (jnp.int32(0), f32(1.0), jnp.asarray(False), jnp.asarray(False), f32(0.0))
    i, frac, accepted, _, kl = jax.lax.while_loop(cond, body, init)
    step = jnp.where(accepted, frac * direction, jnp.zeros_like(direction))
    return step, jnp.where(accepted, i, 0).astype(jnp.int32), kl


# ----------------------------------------------------------------------------- the epoch update


def second_order_update(key: Array, state: common.AlgoState, batch: common.Batch, cfg: Any,
                        method: str) -> tuple[common.AlgoState, dict]:
    """One epoch of CPO (``method="cpo"``) or PCPO (``method="pcpo"``): actor step, then critics."""
    new_actor, actor_metrics = actor_step(state.params.actor, batch, cfg, method)
    state = state._replace(params=state.params._replace(actor=new_actor))
    state, critic_metrics = common.critic_update(key, state, batch, cfg)
    metrics = {"Loss/Loss_pi": actor_metrics.pop("Loss/Loss_pi")}
    metrics.update(critic_metrics)
    metrics.update(actor_metrics)
    return state, metrics


def actor_step(actor: Any, batch: common.Batch, cfg: Any, method: str) -> tuple[Any, dict]:
    """OmniSafe's ``CPO._update_actor`` / ``PCPO._update_actor`` on the whole batch: (new actor, metrics)."""
    a = cfg.algo_cfgs
    act_fn = cfg.model_cfgs.actor.activation
    theta_old, unravel = ravel_pytree(actor)
    obs, act, logp_old = batch.obs, batch.act, batch.logp

    def dist(theta, o):
        return nets.actor_dist(unravel(theta), o, act_fn)

    def ratio_of(theta):
        mean, std = dist(theta, obs)
        return jnp.exp(nets.gaussian_log_prob(mean, std, act) - logp_old), mean, std

    def loss_r_fn(theta):
        return -jnp.mean(ratio_of(theta)[0] * batch.adv_r)

    def loss_c_fn(theta):
        return jnp.mean(ratio_of(theta)[0] * batch.adv_c)

    loss_r_before, grad_r = jax.value_and_grad(loss_r_fn)(theta_old)
    g = -grad_r
    loss_c_before, b = jax.value_and_grad(loss_c_fn)(theta_old)

    # Fisher-vector products of NaturalPG._fvp: the Hessian of the mean KL(pi_old || pi_theta)
    # over obs[::fvp_sample_freq] at theta_old, in closed form (make_gaussian_fvp; the test
    # suite checks it against the autodiff Hessian of make_fvp)
    fvp_obs = obs[:: a.fvp_sample_freq]
    mask = ravel_pytree(jax.tree_util.tree_map(jnp.zeros_like, actor) | {"log_std": jnp.ones_like(actor["log_std"])})[0]
    fvp = make_gaussian_fvp(lambda t: dist(t, fvp_obs)[0], jnp.exp(actor["log_std"]), mask, theta_old,
                            a.cg_damping)
    quad = quadratic(g, b, fvp, a.cg_iters)
    jc = batch.ep_cost
    c = (jc - cfg.cost_limit).astype(jnp.float32)
    if method == "cpo":
        direction, info = cpo_direction(g, b, c, quad, a.target_kl)
        total_steps = 20
        optim_case = info["Misc/OptimCase"]
    elif method == "pcpo":
        direction, info = pcpo_direction(g, b, c, quad, a.target_kl, fvp)
        total_steps = 200
        optim_case = jnp.int32(0)  # PCPO calls _cpo_search_step with its default optim_case=0
    else:
        raise ValueError(f"unknown second-order method {method!r}")

    p_mean, p_std = dist(theta_old, obs)

    def evaluate(theta):
        ratio, mean, std = ratio_of(theta)
        kl = jnp.mean(gaussian_kl_per_dim(p_mean, jnp.broadcast_to(p_std, mean.shape), mean,
                                          jnp.broadcast_to(std, mean.shape)))
        valid = ~jnp.any(jnp.isnan(mean)) & jnp.all(std > 0)
        return Evaluation(-jnp.mean(ratio * batch.adv_r), jnp.mean(ratio * batch.adv_c), kl, valid)

    # OmniSafe asserts on non-finite x, r, s; here a non-finite direction (or no episode
    # statistics yet, Jc NaN) leaves the actor unchanged.
    usable = jnp.all(jnp.isfinite(direction)) & jnp.isfinite(jc)
    direction = jnp.where(usable, direction, 0.0)
    step, accept_step, kl = cpo_line_search(evaluate, theta_old, direction, c, optim_case, a.target_kl,
                                            loss_r_before, loss_c_before, total_steps,
                                            corrected=a.line_search_mode == "corrected")
    step = jnp.where(usable, step, 0.0)
    accept_step = jnp.where(usable, accept_step, 0)
    theta_new = theta_old + step
    new_actor = unravel(theta_new)

    ratio, mean, std = ratio_of(theta_new)
    loss_pi = -jnp.mean(ratio * batch.adv_r) + jnp.mean(ratio * batch.adv_c)

    f32 = jnp.float32
    metrics = {"Loss/Loss_pi": loss_pi}
    metrics.update({
        "Train/Entropy": jnp.mean(nets.gaussian_entropy(std)),
        "Train/PolicyRatio": jnp.mean(ratio),
        "Train/PolicyRatio/Min": jnp.min(ratio),
        "Train/PolicyRatio/Max": jnp.max(ratio),
        "Train/PolicyRatio/Std": jnp.std(ratio),
        "Train/KL": kl,
        "Train/StopIter": f32(a.update_iters),
        "Value/Adv": jnp.mean(batch.adv_r),
        "Misc/AcceptanceStep": accept_step.astype(f32),
        "Misc/Alpha": jnp.sqrt(2.0 * a.target_kl / (quad.xHx + 1e-8)),
        "Misc/FinalStepNorm": jnp.linalg.norm(step),
        "Misc/xHx": quad.xHx,
        "Misc/H_inv_g": jnp.linalg.norm(quad.x),
        "Misc/gradient_norm": jnp.linalg.norm(g),
        "Misc/cost_gradient_norm": jnp.linalg.norm(b),
        "Misc/q": quad.q,
        "Misc/r": quad.r,
        "Misc/s": quad.s,
    })
    metrics.update({k: jnp.asarray(v, f32) for k, v in info.items()})
    return new_actor, {k: jnp.asarray(v, f32) for k, v in metrics.items()}
