"""DAgger (Ross, Gordon & Bagnell 2011): imitate the DP's reward-optimal policy on the states the learner visits.

    eng = DAggerEngine(cfg, expert=Expert(act, tabs))   # act(tabs, ca, T, t, jumped) -> actions (n,)
    carry = eng.init(seeds)                              # stacked over seeds (leading axis)
    carry, metrics = eng.epoch(carry)                    # one round of every seed: jit(vmap(round))

The expert is injected (``exotherm.experiments.train`` loads it from an ``exotherm oracle`` folder):
the algorithms' layer does not import the oracle's.  One round (an "epoch" of the run folder: a
progress.csv row, a checkpoint), per seed, read top to bottom in :meth:`DAggerEngine._round`:

1. **Roll out** ``steps_per_epoch / horizon`` full episodes of the JAX env (the config's task).  The
   learner acts on what a deployed policy sees (:func:`policy_input`): the task's noisy observation
   [C_A, T, a_{t-1}, (t / H)] and, with ``algo_cfgs.observe_jump``, the flag of the jump detector on
   the measurement (:mod:`exotherm.task.jump`).  In the first ``algo_cfgs.expert_rounds`` rounds the
   expert acts instead (DAgger's beta_1 = 1; beta_i = 0 after).
2. **Label** every step with the expert's action at the TRUE state visited: (C_A, T, t, jumped) with
   jumped = t > disturbance step (the DP's flag, not the detector's).
3. **Aggregate**: append (policy input, label) to the data set D, a fixed buffer of
   ``epochs * steps_per_epoch`` rows (fixed shapes under jit; ``count`` rows filled).
4. **Fit** the MLP (:mod:`exotherm.algos.networks`, ``model_cfgs.actor``) by mean-squared regression
   on D: ``update_iters * ceil(steps_per_epoch / batch_size)`` Adam steps (optax), minibatches of
   ``batch_size`` rows drawn uniformly from D, the gradient clipped by ``max_grad_norm``, the
   learning rate ``model_cfgs.actor.lr`` (decaying linearly over the rounds with
   ``linear_lr_decay``).  The observation normaliser (``obs_normalize``) is D's mean and std,
   set before the fit and frozen until the next round.

Logged per round: ``Imitation/ErrorOnPolicy`` (mean |a_learner - a*| on the round's fresh states,
with the learner that visited them: the on-policy imitation error), ``Imitation/MSE`` (the fitted
learner's mean squared error on D), the round's ``Metrics/EpRet|EpCost|EpLen``, ``Imitation/Rows``.
The carry has the fields the run folder's writer reads (``algo.params.actor``, ``norms.obs``), so
``policy.npz`` is the ordinary deterministic actor (plus its ``jump_detector`` flag).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from exotherm.algos import common
from exotherm.algos import networks as nets
from exotherm.algos.normalize import STD_FLOOR, NormState, norm_apply, norm_init
from exotherm.envs.jax_env import CSTRJaxEnv, EnvParams
from exotherm.model import integrators
from exotherm.task import jump

Array = Any

COLUMNS = ("Imitation/ErrorOnPolicy", "Imitation/MSE", "Imitation/Beta", "Imitation/Rows")


@dataclasses.dataclass(frozen=True, eq=False)  # identity hash: a jit-static closure over the expert
class Expert:
    """The expert: ``act(tabs, ca, T, t, jumped) -> actions`` at true states (n,); ``tabs`` is its data."""

    act: Callable[..., Array]
    tabs: Any


class LearnerParams(NamedTuple):
    actor: dict  # {"mean": MLP, "log_std": zeros}: the run folder's deterministic actor


class Learner(NamedTuple):
    params: LearnerParams
    opt: Any  # optax state of the mean MLP


class Norms(NamedTuple):
    obs: NormState  # D's statistics of the policy input


class Aggregate(NamedTuple):
    x: Array  # (N, in_dim) policy inputs
    y: Array  # (N,) expert actions
    count: Array  # () int32 rows filled


class DAggerCarry(NamedTuple):
    algo: Learner
    norms: Norms
    data: Aggregate
    key: Array
    epoch: Array  # () int32: rounds completed


def input_dim(task: Any, observe_jump: bool) -> int:
    """Entries of the policy input: the task's observation (+ the jump flag)."""
    return int(task.obs_dim) + int(observe_jump)


def policy_input(obs: Array, flag: Array, observe_jump: bool) -> Array:
    """The deployed policy's input: the task's observation, then the detector's flag (0/1) if observed."""
    if not observe_jump:
        return obs
    return jnp.concatenate([obs, flag.astype(obs.dtype)[None]], axis=-1)


def _optimizer(cfg: Any) -> optax.GradientTransformation:
    a = cfg.algo_cfgs
    chain = [optax.clip_by_global_norm(a.max_grad_norm)] if a.use_max_grad_norm else []
    return optax.chain(*chain, optax.scale_by_adam())


def check_supported(cfg: Any, task: Any) -> None:
    """Settings DAgger cannot run with: an error naming the key."""
    spe, H = int(cfg.algo_cfgs.steps_per_epoch), int(task.horizon)
    if spe % H:
        raise ValueError(f"algo_cfgs.steps_per_epoch must be a multiple of the horizon ({H}): DAgger rolls out "
                         f"whole episodes, got {spe}")


class DAggerEngine:
    """Jitted, seed-vmapped DAgger rounds under one (static) config and one expert."""

    def __init__(self, cfg: Any, expert: Expert, env: Any = None):
        cfg = dataclasses.replace(  # as the RL engine: seeds and logger files are not part of a round
            cfg, seed=0, train_cfgs=dataclasses.replace(cfg.train_cfgs, seeds=()),
            logger_cfgs=dataclasses.replace(cfg.logger_cfgs, save_model_freq=1, use_tensorboard=False, log_dir=""))
        self.cfg, self.expert = cfg, expert
        self.env = env if env is not None else CSTRJaxEnv()
        self.env_params = EnvParams(model=cfg.env_cfgs.model, task=cfg.env_cfgs.task)
        self.task, self.model = cfg.env_cfgs.task, cfg.env_cfgs.model
        check_supported(cfg, self.task)
        self.integrate = integrators.make(self.task.integrator_spec, self.model, self.task.dt, "jax")
        self.observe_jump = bool(cfg.algo_cfgs.observe_jump)
        self.in_dim = input_dim(self.task, self.observe_jump)
        self.epochs = common.num_epochs(cfg)
        self.episodes = int(cfg.algo_cfgs.steps_per_epoch) // int(self.task.horizon)
        self.capacity = self.epochs * int(cfg.algo_cfgs.steps_per_epoch)
        self.fit_steps = int(cfg.algo_cfgs.update_iters) * math.ceil(cfg.algo_cfgs.steps_per_epoch
                                                                      / cfg.algo_cfgs.batch_size)
        self.opt = _optimizer(cfg)

    # ------------------------------------------------------------------ the learner
    def act(self, actor: dict, norm: NormState, x: Array) -> Array:
        """The learner's action(s) in [-1, 1] at policy inputs ``x`` (..., in_dim)."""
        a = self.cfg.algo_cfgs
        x = norm_apply(norm, x) if a.obs_normalize else x
        return jnp.clip(nets.mlp(actor["mean"], x, self.cfg.model_cfgs.actor.activation)[..., 0], -1.0, 1.0)

    def _init_one(self, key: Array) -> DAggerCarry:
        k_net, k_run = jax.random.split(key)
        m = self.cfg.model_cfgs
        mean = nets.init_mlp(k_net, [self.in_dim, *m.actor.hidden_sizes, 1], m.weight_initialization_mode)
        actor = {"mean": mean, "log_std": jnp.zeros((1,), jnp.float32)}
        data = Aggregate(jnp.zeros((self.capacity, self.in_dim), jnp.float32), jnp.zeros((self.capacity,), jnp.float32),
                         jnp.zeros((), jnp.int32))
        return DAggerCarry(Learner(LearnerParams(actor), self.opt.init(mean)), Norms(norm_init((self.in_dim,))), data,
                           k_run, jnp.zeros((), jnp.int32))

    # ------------------------------------------------------------------ 1. one episode
    def _episode(self, key: Array, actor: dict, norm: NormState, tabs: Any, by_expert: Array) -> dict:
        """One full episode: the learner (or, ``by_expert``, the expert) acting on the measurement."""
        env, p, task = self.env, self.env_params, self.task
        k_reset, k_steps = jax.random.split(key)
        obs, state = env.reset(k_reset, p)

        def step(c, k):
            obs, state, det, alive = c
            flag = jump.flag(det, obs[1], task, jnp)
            x = policy_input(obs, flag, self.observe_jump)
            jumped = state.t > state.disturbance_step  # the DP's flag: the jump has happened
            a_star = self.expert.act(tabs, state.ca[None], state.T[None], state.t[None], jumped[None])[0]
            a = jnp.where(by_expert, a_star, self.act(actor, norm, x))
            det = jump.advance(det, flag, obs[0], obs[1], a, self.integrate, self.model, task, jnp)
            obs1, state1, r, cost, terminated, _, _ = env.step_env(k, state, a[None], p)
            row = {"x": x, "label": a_star, "valid": alive, "reward": r * alive, "cost": cost * alive}
            keep = alive & ~terminated  # eval mode ends only on a divergence: freeze the episode there
            state1 = jax.tree_util.tree_map(lambda u, v: jnp.where(keep, u, v), state1, state)
            return (jnp.where(keep, obs1, obs), state1, det, keep), row

        keys = jax.random.split(k_steps, task.horizon)
        _, rows = jax.lax.scan(step, (obs, state, jump.init(jnp), jnp.asarray(True)), keys)
        return rows

    # ------------------------------------------------------------------ 4. the fit
    def _fit(self, key: Array, learner: Learner, norm: NormState, data: Aggregate, epoch: Array) -> tuple:
        m, a = self.cfg.model_cfgs, self.cfg.algo_cfgs
        lr = common.actor_lr(self.cfg, epoch)

        def loss(mean: Any, x: Array, y: Array) -> Array:
            x = norm_apply(norm, x) if a.obs_normalize else x
            return jnp.mean((nets.mlp(mean, x, m.actor.activation)[..., 0] - y) ** 2)

        def sgd(c, k):
            mean, opt = c
            idx = jax.random.randint(k, (a.batch_size,), 0, data.count)
            g = jax.grad(loss)(mean, data.x[idx], data.y[idx])
            upd, opt = self.opt.update(g, opt, mean)
            return (optax.apply_updates(mean, jax.tree_util.tree_map(lambda u: -lr * u, upd)), opt), None

        (mean, opt), _ = jax.lax.scan(sgd, (learner.params.actor["mean"], learner.opt),
                                      jax.random.split(key, self.fit_steps))
        actor = dict(learner.params.actor, mean=mean)
        valid = jnp.arange(self.capacity) < data.count
        err = jnp.where(valid, (self.act(actor, norm, data.x) - data.y) ** 2, 0.0)
        return Learner(LearnerParams(actor), opt), jnp.sum(err) / data.count

    # ------------------------------------------------------------------ one round of one seed
    def _round(self, carry: DAggerCarry, tabs: Any) -> tuple[DAggerCarry, dict]:
        key, k_roll, k_fit = jax.random.split(carry.key, 3)
        actor, norm = carry.algo.params.actor, carry.norms.obs
        by_expert = carry.epoch < self.cfg.algo_cfgs.expert_rounds
        # 1-2. roll out and label
        rows = jax.vmap(self._episode, in_axes=(0, None, None, None, None))(
            jax.random.split(k_roll, self.episodes), actor, norm, tabs, by_expert)
        x, y = rows["x"].reshape(-1, self.in_dim), rows["label"].reshape(-1)
        w = rows["valid"].reshape(-1)
        err_on_policy = jnp.sum(w * jnp.abs(self.act(actor, norm, x) - y)) / jnp.sum(w)
        # 3. aggregate (rows of a diverged episode's frozen tail are left out)
        order = jnp.argsort(jnp.where(w, 0, 1), stable=True)  # valid rows first
        n_new = jnp.sum(w).astype(jnp.int32)
        start = carry.data.count
        data = Aggregate(jax.lax.dynamic_update_slice(carry.data.x, x[order], (start, 0)),
                         jax.lax.dynamic_update_slice(carry.data.y, y[order], (start,)), start + n_new)
        # D's statistics, frozen for the fit and the next round
        filled = (jnp.arange(self.capacity) < data.count)[:, None]
        n = data.count.astype(jnp.float32)
        mu = jnp.sum(jnp.where(filled, data.x, 0.0), axis=0) / n
        sumsq = jnp.sum(jnp.where(filled, (data.x - mu) ** 2, 0.0), axis=0)
        std = jnp.maximum(jnp.sqrt(sumsq / jnp.maximum(n - 1.0, 1.0)), STD_FLOOR)
        norm = NormState(mean=mu, sumsq=sumsq, std=std, count=data.count)
        # 4. fit on D
        learner, mse = self._fit(k_fit, carry.algo, norm, data, carry.epoch)
        metrics = {
            "Metrics/EpRet": jnp.mean(jnp.sum(rows["reward"], axis=1)),
            "Metrics/EpCost": jnp.mean(jnp.sum(rows["cost"], axis=1)),
            "Metrics/EpLen": jnp.mean(jnp.sum(rows["valid"], axis=1).astype(jnp.float32)),
            "Train/Epoch": carry.epoch.astype(jnp.float32),
            "Train/LR": common.actor_lr(self.cfg, carry.epoch),
            "TotalEnvSteps": ((carry.epoch + 1) * self.cfg.algo_cfgs.steps_per_epoch).astype(jnp.float32),
            "Loss/Loss_pi": mse,
            "Imitation/ErrorOnPolicy": err_on_policy,
            "Imitation/MSE": mse,
            "Imitation/Beta": by_expert.astype(jnp.float32),
            "Imitation/Rows": data.count.astype(jnp.float32),
        }
        new = DAggerCarry(learner, Norms(norm), data, key, carry.epoch + 1)
        return new, {k: jnp.asarray(v, jnp.float32) for k, v in metrics.items()}

    # ------------------------------------------------------------------ all seeds
    def init(self, seeds: list[int] | tuple[int, ...]) -> DAggerCarry:
        keys = jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])
        return _jit_init(self, keys)

    def epoch(self, carry: DAggerCarry) -> tuple[DAggerCarry, dict]:
        """One round of every seed (the carry is donated: do not reuse the argument)."""
        return _jit_round(self, carry, self.expert.tabs)

    def columns(self, metric_keys: list[str]) -> list[str]:
        """progress.csv header: the RL engine's common columns first, then the imitation columns."""
        first = ("Metrics/EpRet", "Metrics/EpCost", "Metrics/EpLen", "Train/Epoch", "Train/LR", "TotalEnvSteps",
                 "Loss/Loss_pi", "Loss/Loss_pi/Delta", "Time/Total", "Time/Epoch", "Time/FPS", *COLUMNS)
        return list(first) + sorted(k for k in metric_keys if k not in first)

    def _static_key(self) -> tuple:
        return (self.cfg, type(self.env), self.expert)

    def __hash__(self) -> int:
        return hash(self._static_key())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, DAggerEngine) and self._static_key() == other._static_key()


@functools.partial(jax.jit, static_argnums=0)
def _jit_init(engine: DAggerEngine, keys: Array) -> DAggerCarry:
    return jax.vmap(engine._init_one)(keys)


@functools.partial(jax.jit, static_argnums=0, donate_argnums=1)
def _jit_round(engine: DAggerEngine, carry: DAggerCarry, tabs: Any) -> tuple[DAggerCarry, dict]:
    return jax.vmap(engine._round, in_axes=(0, None))(carry, tabs)
