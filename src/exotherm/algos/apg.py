"""APG: analytic policy gradients, the episode's return backpropagated through the JAX reactor.

    eng = APGEngine(cfg)
    carry = eng.init(seeds)              # stacked over seeds (leading axis)
    carry, metrics = eng.epoch(carry)    # one epoch of every seed: jit(vmap(epoch))

The policy is the deterministic actor (the mean MLP of :mod:`exotherm.algos.networks`, ``model_cfgs.actor``)
acting on what a deployed policy sees (:func:`exotherm.algos.dagger.policy_input`: the task's noisy
observation and, with ``algo_cfgs.observe_jump``, the jump detector's flag).  One epoch, per seed:

1. **Sample** ``steps_per_epoch / horizon`` episodes of the config's task as the JAX env draws them
   (``CSTRJaxEnv.reset``: C_A(0), T(0), the disturbance step; the measurement noise as ``step_env``
   draws it), stepped by the one episode stepper (:func:`exotherm.task.episode.step`, frozen once ended).
2. **Windows**: the horizon is cut into windows of ``algo_cfgs.truncation_length`` steps (Brax APG's
   ``truncation_length``, SHAC's short horizon).  Each window is simulated from the state the previous
   one reached, with the gradient stopped there, and takes one Adam step on the window's loss

       L = -mean over episodes and window steps of (r_t - lambda c_t) / (1 + lambda)

   (the task's reward and cost, eq. 14-16; the cost, cost_weight * max(0, T - T_soft)^2, is a squared
   hinge and differentiable as it is; ``lambda`` is the Lagrange multiplier of E[C] <= cost_limit,
   :mod:`exotherm.algos.lagrange`, updated once per epoch from the epoch's mean episode cost).
3. **Differentiable integrator** (:func:`make_integrator`): the state is the env's own (its adaptive
   RODAS4, or whatever ``env_cfgs.task.integrator`` says, exactly); the gradient of a sample is that
   of ``algo_cfgs.grad_substeps`` RK4 steps at the same state, action and coolant temperature (a
   surrogate Jacobian: the adaptive loop cannot be reverse-differentiated).  A sample whose RK4
   Jacobian product is non-finite (an ignition front, where explicit RK4 is unstable) passes no
   gradient: the window is truncated there.  The measured one-step error of the RK4 scheme against
   RODAS4 is in docs/algorithms.md ("APG") and bounded by ``tests/test_apg.py``.
4. **Guarded step**: the gradient is clipped by global norm (``max_grad_norm``); a step whose loss
   or gradient is NaN/inf is refused (parameters and optimiser unchanged) and counted
   (``Train/RefusedSteps``).  The observation normaliser (``obs_normalize``) holds the statistics of
   every policy input seen before the window, from a prior of the task's ranges (:func:`norm_prior`),
   frozen within the window.

Logged per epoch: ``Metrics/EpRet|EpCost|EpLen`` of the epoch's episodes (under the policy as it
learned through them), ``Loss/Loss_pi`` (mean loss of the steps taken), ``Train/GradNorm`` (their
mean pre-clip norm), ``Train/RefusedSteps``, ``Metrics/LagrangeMultiplier`` (the lambda the epoch used).  The
carry has the fields the run folder's writer reads (``algo.params.actor``, ``norms.obs``).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from exotherm.algos import common, lagrange
from exotherm.algos import networks as nets
from exotherm.algos.dagger import LearnerParams, Norms, input_dim, policy_input
from exotherm.algos.normalize import STD_FLOOR, NormState, norm_apply, norm_push_batch
from exotherm.envs.jax_env import CSTRJaxEnv, EnvParams
from exotherm.model import integrators
from exotherm.model.step_kernels import rk4_sample
from exotherm.task import core, episode, jump

Array = Any
sg = jax.lax.stop_gradient

#: The RK4 gradient path is trusted where its sample reaches the env's T within this [K] (the measured
#: bound below T_hard is 2.4 mK at 8 substeps, docs/algorithms.md; the measurement noise is 0.25 K).
GRAD_TRUST_K = 0.1

COLUMNS = ("Train/GradNorm", "Train/RefusedSteps", "Train/Windows", "Metrics/LagrangeMultiplier")


class APGLearner(NamedTuple):
    params: LearnerParams
    opt: Any  # torch-Adam state of the mean MLP (common.ADAM)
    lagrange: lagrange.LagrangeState


class APGCarry(NamedTuple):
    algo: APGLearner
    norms: Norms
    key: Array
    epoch: Array  # () int32: epochs completed
    refused: Array  # () int32: refused steps since the start


class Roll(NamedTuple):
    """Episodes in progress (leading axis: episodes): the stepper's episode and the jump detector."""

    ep: episode.Episode
    det: jump.DetectorState


def make_integrator(integrate: Any, model: Any, dt: float, substeps: int, trust: float = GRAD_TRUST_K) -> Any:
    """``integrate(ca, T, Tc)`` (the env's sample integrator) with the reverse-mode derivative of
    ``substeps`` RK4 steps over ``dt`` [min] at the same inputs, where that scheme reaches the env's
    T within ``trust`` [K]; elsewhere (an ignition front, where explicit RK4 is unstable) and where the
    product is not finite the sample passes no gradient."""

    def rk4(ca: Array, T: Array, Tc: Array) -> tuple[Array, Array]:
        return rk4_sample(ca, T, Tc, dt, model, substeps, jnp)

    @jax.custom_vjp
    def f(ca: Array, T: Array, Tc: Array) -> tuple[Array, Array]:
        return integrate(ca, T, Tc)

    def fwd(ca: Array, T: Array, Tc: Array) -> tuple:
        out = integrate(ca, T, Tc)
        return out, (ca, T, Tc, out[1])

    def bwd(res: tuple, g: tuple) -> tuple:
        ca, T, Tc, T_env = res
        (_, T4), vjp = jax.vjp(rk4, ca, T, Tc)
        trusted = jnp.abs(T4 - T_env) <= trust  # False for NaN
        return tuple(jnp.where(trusted & jnp.isfinite(x), x, 0.0) for x in vjp(g))

    f.defvjp(fwd, bwd)
    return f


def norm_prior(task: Any, observe_jump: bool, n: int) -> NormState:
    """The observation normaliser before any data: ``n`` pseudo-samples with the task's ranges' moments
    (C_A(0), T(0) uniform on their ranges, a_{t-1} on [-1, 1], the clock on [0, 1], the flag 0/1)."""
    (c0, c1), (t0, t1) = task.init_CA_range, task.init_T_range
    cols = [((c0 + c1) / 2, (c1 - c0) / 12 ** 0.5), ((t0 + t1) / 2, (t1 - t0) / 12 ** 0.5)]
    if task.observe_previous_action:
        cols.append((0.0, 1 / 3 ** 0.5))
    if task.observe_time:
        cols.append((0.5, 1 / 12 ** 0.5))
    if observe_jump:
        cols.append((0.5, 0.5))
    mean = jnp.asarray([m for m, _ in cols], jnp.float32)
    std = jnp.maximum(jnp.asarray([s for _, s in cols], jnp.float32), STD_FLOOR)
    return NormState(mean=mean, sumsq=std ** 2 * (n - 1), std=std, count=jnp.asarray(n, jnp.int32))


def check_supported(cfg: Any, task: Any) -> None:
    """Settings APG cannot run with: an error naming the key."""
    a, H = cfg.algo_cfgs, int(task.horizon)
    if int(a.steps_per_epoch) % H:
        raise ValueError(f"algo_cfgs.steps_per_epoch must be a multiple of the horizon ({H}): APG simulates whole "
                         f"episodes, got {a.steps_per_epoch}")
    if H % int(a.truncation_length):
        raise ValueError(f"algo_cfgs.truncation_length must divide the horizon ({H}), got {a.truncation_length}")


class APGEngine:
    """Jitted, seed-vmapped APG epochs under one (static) config."""

    def __init__(self, cfg: Any, env: Any = None):
        cfg = dataclasses.replace(  # as the RL engine: seeds and logger files are not part of an epoch
            cfg, seed=0, train_cfgs=dataclasses.replace(cfg.train_cfgs, seeds=()),
            logger_cfgs=dataclasses.replace(cfg.logger_cfgs, save_model_freq=1, use_tensorboard=False, log_dir=""))
        self.cfg = cfg
        self.env = env if env is not None else CSTRJaxEnv()
        self.env_params = EnvParams(model=cfg.env_cfgs.model, task=cfg.env_cfgs.task)
        self.task, self.model = cfg.env_cfgs.task, cfg.env_cfgs.model
        check_supported(cfg, self.task)
        self.env_integrate = integrators.make(self.task.integrator_spec, self.model, self.task.dt, "jax")
        self.integrate = make_integrator(self.env_integrate, self.model, self.task.dt, int(cfg.algo_cfgs.grad_substeps))
        self.observe_jump = bool(cfg.algo_cfgs.observe_jump)
        self.in_dim = input_dim(self.task, self.observe_jump)
        self.epochs = common.num_epochs(cfg)
        self.episodes = int(cfg.algo_cfgs.steps_per_epoch) // int(self.task.horizon)
        self.window = int(cfg.algo_cfgs.truncation_length)
        self.n_windows = int(self.task.horizon) // self.window

    # ------------------------------------------------------------------ the policy
    def act(self, mean: Any, norm: NormState, x: Array) -> Array:
        """The actor's mean action at policy inputs ``x`` (..., in_dim), unclipped (the task clips it)."""
        x = norm_apply(norm, x) if self.cfg.algo_cfgs.obs_normalize else x
        return nets.mlp(mean, x, self.cfg.model_cfgs.actor.activation)[..., 0]

    def _init_one(self, key: Array) -> APGCarry:
        k_net, k_run = jax.random.split(key)
        m = self.cfg.model_cfgs
        mean = nets.init_mlp(k_net, [self.in_dim, *m.actor.hidden_sizes, 1], m.weight_initialization_mode)
        actor = {"mean": mean, "log_std": jnp.zeros((1,), jnp.float32)}
        lag = lagrange.lagrange_init(self.cfg.lagrange_cfgs)
        learner = APGLearner(LearnerParams(actor), common.ADAM.init(mean), lag)
        norm = norm_prior(self.task, self.observe_jump, self.episodes)
        return APGCarry(learner, Norms(norm), k_run, jnp.zeros((), jnp.int32),
                        jnp.zeros((), jnp.int32))

    # ------------------------------------------------------------------ 1. sampled episodes
    def start(self, key: Array) -> Roll:
        """``episodes`` fresh episodes, drawn by the env's reset (leading axis: episodes)."""

        def one(k: Array) -> Roll:
            obs, state = self.env.reset(k, self.env_params)
            return Roll(episode.Episode(state, obs.astype(state.T.dtype), jnp.asarray(True)), jump.init(jnp))

        return jax.vmap(one)(jax.random.split(key, self.episodes))

    # ------------------------------------------------------------------ 2. one window
    def window_loss(self, mean: Any, norm: NormState, lam: Array, roll: Roll, keys: Array) -> tuple[Array, tuple]:
        """The window's loss from the episodes ``roll`` (gradient stopped at their state), ``keys``
        (episodes, window) the noise keys; aux: (roll reached, rewards, costs, counted, inputs)."""
        task, model = self.task, self.model
        roll = jax.tree_util.tree_map(sg, roll)

        def one(r: Roll, ks: Array) -> tuple:
            def step(c: Roll, k: Array) -> tuple:
                ep, det = c
                flag = jump.flag(det, ep.obs[1], task, jnp)
                x = policy_input(ep.obs, flag, self.observe_jump)
                a = self.act(mean, norm, x)
                if self.observe_jump:  # the detector's prediction carries no gradient (booleans only)
                    det = jump.advance(det, flag, sg(ep.obs[0]), sg(ep.obs[1]), sg(a), self.env_integrate, model,
                                       task, jnp)
                noise = jax.random.normal(k, (2,), dtype=ep.state.T.dtype)  # as CSTRJaxEnv.step_env draws it
                ep, out = episode.step(ep, a, noise, self.integrate, model, task, jnp, core.observe, freeze=True)
                w = out.counted
                return Roll(ep, det), (jnp.where(w, out.reward, 0.0), jnp.where(w, out.cost, 0.0), w, sg(x))

            return jax.lax.scan(step, r, ks)

        roll1, (r, c, w, x) = jax.vmap(one)(roll, keys)
        obj = (r - lam * c) / (1.0 + lam)
        loss = -jnp.mean(obj)
        return loss, (roll1, r, c, w, x)

    def window_update(self, learner: APGLearner, norm: NormState, roll: Roll, keys: Array,
                      lr: Array) -> tuple[APGLearner, dict, tuple]:
        """One guarded Adam step on the window's loss: refused (learner unchanged) if loss or gradient is not finite."""
        mean, lam = learner.params.actor["mean"], learner.lagrange.multiplier
        (loss, aux), g = jax.value_and_grad(self.window_loss, has_aux=True)(mean, norm, lam, roll, keys)
        return (*guarded_step(learner, loss, g, lr, self.cfg), aux)

    # ------------------------------------------------------------------ one epoch of one seed
    def _epoch(self, carry: APGCarry) -> tuple[APGCarry, dict]:
        a = self.cfg.algo_cfgs
        key, k_start, k_noise = jax.random.split(carry.key, 3)
        roll = self.start(k_start)
        norm = carry.norms.obs
        keys = jax.random.split(k_noise, self.episodes * int(self.task.horizon)).reshape(
            self.episodes, self.n_windows, self.window, -1)
        lr = common.actor_lr(self.cfg, carry.epoch)
        lam = carry.algo.lagrange.multiplier

        def body(c: tuple, ks: Array) -> tuple:
            learner, norm, roll = c
            learner, info, (roll, r, cost, w, x) = self.window_update(learner, norm, roll, ks, lr)
            if a.obs_normalize:
                norm = norm_push_batch(norm, x.reshape(-1, self.in_dim), w.reshape(-1))
            return (learner, norm, roll), (info, r, cost, w)

        (learner, norm, _), (info, r, cost, w) = jax.lax.scan(body, (carry.algo, norm, roll),
                                                                jnp.swapaxes(keys, 0, 1))
        ep_ret = jnp.mean(jnp.sum(r, axis=(0, 2)))  # (windows, episodes, steps) -> per episode
        ep_cost = jnp.mean(jnp.sum(cost, axis=(0, 2)))
        ep_len = jnp.mean(jnp.sum(w, axis=(0, 2)).astype(jnp.float32))
        learner = learner._replace(lagrange=lagrange.lagrange_update(learner.lagrange, ep_cost, self.cfg.lagrange_cfgs))
        refused = jnp.sum(info["refused"]).astype(jnp.int32)
        metrics = {
            "Metrics/EpRet": ep_ret,
            "Metrics/EpCost": ep_cost,
            "Metrics/EpLen": ep_len,
            "Train/Epoch": carry.epoch.astype(jnp.float32),
            "Train/LR": lr,
            "TotalEnvSteps": ((carry.epoch + 1) * a.steps_per_epoch).astype(jnp.float32),
            "Loss/Loss_pi": jnp.nanmean(jnp.where(info["refused"], jnp.nan, info["loss"])),
            "Train/GradNorm": jnp.nanmean(jnp.where(info["refused"], jnp.nan, info["grad_norm"])),
            "Train/RefusedSteps": refused.astype(jnp.float32),
            "Train/Windows": jnp.float32(self.n_windows),
            "Metrics/LagrangeMultiplier": lam,
        }
        new = APGCarry(learner, Norms(norm), key, carry.epoch + 1, carry.refused + refused)
        return new, {k: jnp.asarray(v, jnp.float32) for k, v in metrics.items()}

    # ------------------------------------------------------------------ all seeds
    def init(self, seeds: list[int] | tuple[int, ...]) -> APGCarry:
        keys = jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])
        return _jit_init(self, keys)

    def epoch(self, carry: APGCarry) -> tuple[APGCarry, dict]:
        """One epoch of every seed (the carry is donated: do not reuse the argument)."""
        return _jit_epoch(self, carry)

    def columns(self, metric_keys: list[str]) -> list[str]:
        """progress.csv header: the RL engine's common columns first, then APG's."""
        first = ("Metrics/EpRet", "Metrics/EpCost", "Metrics/EpLen", "Train/Epoch", "Train/LR", "TotalEnvSteps",
                 "Loss/Loss_pi", "Loss/Loss_pi/Delta", "Time/Total", "Time/Epoch", "Time/FPS", *COLUMNS)
        return list(first) + sorted(k for k in metric_keys if k not in first)

    def _static_key(self) -> tuple:
        return (self.cfg, type(self.env))

    def __hash__(self) -> int:
        return hash(self._static_key())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, APGEngine) and self._static_key() == other._static_key()


def guarded_step(learner: APGLearner, loss: Array, grads: Any, lr: Array, cfg: Any) -> tuple[APGLearner, dict]:
    """:func:`common.apply_grads` on the actor's mean MLP unless ``loss`` or the gradient's norm is NaN/inf,
    in which case ``learner`` is returned unchanged; info: loss, pre-clip gradient norm, refused."""
    gnorm = optax.tree.norm(grads)
    ok = jnp.isfinite(loss) & jnp.isfinite(gnorm)
    mean = learner.params.actor["mean"]
    safe = jax.tree_util.tree_map(lambda g: jnp.where(ok, g, 0.0), grads)  # keep Adam's moments finite
    new_mean, new_opt = common.apply_grads(mean, learner.opt, safe, lr, cfg)
    keep = functools.partial(jax.tree_util.tree_map, lambda n, o: jnp.where(ok, n, o))
    actor = dict(learner.params.actor, mean=keep(new_mean, mean))
    out = learner._replace(params=LearnerParams(actor), opt=keep(new_opt, learner.opt))
    return out, {"loss": loss, "grad_norm": gnorm, "refused": ~ok}


@functools.partial(jax.jit, static_argnums=0)
def _jit_init(engine: APGEngine, keys: Array) -> APGCarry:
    return jax.vmap(engine._init_one)(keys)


@functools.partial(jax.jit, static_argnums=0, donate_argnums=1)
def _jit_epoch(engine: APGEngine, carry: APGCarry) -> tuple[APGCarry, dict]:
    return jax.vmap(engine._epoch)(carry)
