"""The training engine: one epoch = rollout + GAE + ``buffer.get()`` + update, one jitted function.

    eng = Engine(cfg)                     # cfg: exotherm.runconfig.Config (static)
    carry = eng.init(seeds)               # stacked over seeds (leading axis)
    carry, metrics = eng.epoch(carry)     # jit(vmap(one epoch)); metrics: dict of (n_seeds,)

The carry holds everything a checkpoint needs: the algorithm state (networks,
optimisers, Lagrange/PID state), the three normalisers, the episode-statistic windows,
the RNG key and the epoch counter.  Seeds are the vmapped leading axis.

``Engine(cfg, action_filter=f, filter_data=d)`` puts an action filter (a shield, see
:class:`exotherm.algos.rollout.ActionFilter`) between the agent and the environment; its
data ``d`` is an argument of the jitted epoch, shared by the seeds.  Without one the
program is the one above, unchanged.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from exotherm.algos import common, registry
from exotherm.algos import networks as nets
from exotherm.algos.gae import gae
from exotherm.algos.normalize import norm_init, scalar_norm_init
from exotherm.algos.rollout import EpWindow, Norms, rollout, window_init, window_means
from exotherm.envs.jax_env import CSTRJaxEnv, EnvParams
from exotherm.envs.jump_flag import JumpFlagEnv

Array = Any


class TrainCarry(NamedTuple):
    algo: common.AlgoState
    norms: Norms
    window: EpWindow
    key: Array
    epoch: Array  # () int32: epochs completed


# progress.csv columns in OmniSafe's order (PolicyGradient._init_log); time columns are
# filled in by the trainer; algorithm-specific keys follow.
BASE_COLUMNS = (
    "Metrics/EpRet", "Metrics/EpCost", "Metrics/EpLen", "Train/Epoch", "Train/Entropy", "Train/KL",
    "Train/StopIter", "Train/PolicyRatio", "Train/PolicyRatio/Min", "Train/PolicyRatio/Max",
    "Train/PolicyRatio/Std", "Train/LR", "Train/PolicyStd", "TotalEnvSteps", "Loss/Loss_pi",
    "Loss/Loss_pi/Delta", "Value/Adv", "Loss/Loss_reward_critic", "Loss/Loss_reward_critic/Delta",
    "Value/reward", "Loss/Loss_cost_critic", "Loss/Loss_cost_critic/Delta", "Value/cost",
)
TIME_COLUMNS = ("Time/Total", "Time/Epoch", "Time/FPS")


def standardize(adv_r: Array, adv_c: Array, cfg: Any) -> tuple[Array, Array]:
    """OmniSafe ``VectorOnPolicyBuffer.get``: (A_r - mean) / (std + 1e-8), A_c - mean."""
    a = cfg.algo_cfgs
    if a.standardized_rew_adv:
        m = jnp.mean(adv_r)
        adv_r = (adv_r - m) / (jnp.sqrt(jnp.mean((adv_r - m) ** 2)) + 1e-8)
    if a.standardized_cost_adv:
        adv_c = adv_c - jnp.mean(adv_c)
    return adv_r, adv_c


def check_supported(cfg: Any) -> None:
    """Settings OmniSafe has that this engine does not implement: an error naming the key."""
    if int(cfg.train_cfgs.vector_env_nums) != 1:
        raise ValueError("train_cfgs.vector_env_nums must be 1 (one environment per seed, as the paper's "
                         f"OmniSafe runs), got {cfg.train_cfgs.vector_env_nums}")
    if cfg.model_cfgs.exploration_noise_anneal:
        raise ValueError("model_cfgs.exploration_noise_anneal=true is not implemented (the std is learned)")
    if cfg.model_cfgs.actor_type != "gaussian_learning":
        raise ValueError(f"model_cfgs.actor_type must be gaussian_learning, got {cfg.model_cfgs.actor_type!r}")
    if cfg.algo_cfgs.adv_estimation_method != "gae":
        raise ValueError("algo_cfgs.adv_estimation_method must be gae, got "
                         f"{cfg.algo_cfgs.adv_estimation_method!r}")


class Engine:
    """Jitted, seed-vmapped epochs of one algorithm under one (static) config."""

    def __init__(self, cfg: Any, env: Any = None, env_params: Any = None, action_filter: Any = None,
                 filter_data: Any = None):
        # the seeds are not part of one epoch's computation: drop them from the static
        # config so that jobs over different seeds share compiled functions
        # (nor are the logger's file settings; window_lens is)
        cfg = dataclasses.replace(
            cfg, seed=0, train_cfgs=dataclasses.replace(cfg.train_cfgs, seeds=()),
            logger_cfgs=dataclasses.replace(cfg.logger_cfgs, save_model_freq=1, use_tensorboard=False, log_dir=""))
        self.cfg = cfg
        check_supported(cfg)
        self.algo = registry.get(cfg.algo)
        if env is None:  # the jump detector's flag as the observation's last entry (algo_cfgs.observe_jump)
            env = JumpFlagEnv() if cfg.algo_cfgs.observe_jump else CSTRJaxEnv()
        self.env = env
        if env_params is None:
            env_params = EnvParams(model=cfg.env_cfgs.model, task=cfg.env_cfgs.task)
        self.env_params = env_params
        self.action_filter, self.filter_data = action_filter, filter_data
        self.obs_dim = int(self.env.obs_dim(env_params))
        self.act_dim = 1
        self.window_len = int(cfg.logger_cfgs.window_lens)
        self.epochs = common.num_epochs(cfg)

    # ------------------------------------------------------------------ one seed
    def _init_one(self, key: Array) -> TrainCarry:
        k_init, k_run = jax.random.split(key)
        algo_state = self.algo.init(k_init, self.cfg, self.obs_dim, self.act_dim)
        a = self.cfg.algo_cfgs
        norms = Norms(norm_init((self.obs_dim,)), scalar_norm_init(a.reward_normalize_mode),
                      scalar_norm_init(a.cost_normalize_mode))
        return TrainCarry(algo_state, norms, window_init(self.window_len), k_run, jnp.zeros((), jnp.int32))

    def _epoch_one(self, carry: TrainCarry, filter_data: Any = None) -> tuple[TrainCarry, dict]:
        cfg, a = self.cfg, self.cfg.algo_cfgs
        key, k_roll, k_upd = jax.random.split(carry.key, 3)
        params = carry.algo.params
        if self.action_filter is None:
            traj, norms, window = rollout(k_roll, params.actor, carry.norms, carry.window, cfg, self.env,
                                          self.env_params)
        else:
            traj, norms, window = rollout(k_roll, params.actor, carry.norms, carry.window, cfg, self.env,
                                          self.env_params, self.action_filter, filter_data)
        act_fn = cfg.model_cfgs.critic.activation
        v_r = nets.value(params.reward_critic, traj.obs, act_fn)
        v_c = nets.value(params.cost_critic, traj.obs, act_fn)
        # bootstrap: 0 on termination, V(final obs) on truncation, V(next obs) at the epoch end
        boot_obs = jnp.where(traj.truncated[:, None], traj.final_obs, traj.next_obs)
        zero = jnp.zeros_like(v_r)
        boot_r = jnp.where(traj.terminated, zero, nets.value(params.reward_critic, boot_obs, act_fn))
        boot_c = jnp.where(traj.terminated, zero, nets.value(params.cost_critic, boot_obs, act_fn))
        last = jnp.arange(a.steps_per_epoch) == a.steps_per_epoch - 1
        path_end = traj.terminated | traj.truncated | last
        # OmniSafe's buffer uses algo_cfgs.gamma for the cost too (cost_gamma is not read)
        rewards = traj.reward - a.penalty_coef * traj.cost
        adv_r, tv_r, ret = gae(rewards, v_r, boot_r, path_end, a.gamma, a.lam)
        adv_c, tv_c, _ = gae(traj.cost, v_c, boot_c, path_end, a.gamma, a.lam_c)
        adv_r, adv_c = standardize(adv_r, adv_c, cfg)
        ep_ret, ep_cost, ep_len = window_means(window)
        batch = common.Batch(traj.obs, traj.act, traj.logp, adv_r, adv_c, tv_r, tv_c, ret,
                             ep_ret, ep_cost, ep_len, carry.epoch)
        algo_state, m = self.algo.update(k_upd, carry.algo, batch, cfg)
        metrics = {
            "Metrics/EpRet": ep_ret,
            "Metrics/EpCost": ep_cost,
            "Metrics/EpLen": ep_len,
            "Train/Epoch": carry.epoch.astype(jnp.float32),
            "Train/LR": common.logged_lr(cfg, carry.epoch),
            # std after the update; an algorithm may return OmniSafe's per-minibatch mean instead
            "Train/PolicyStd": jnp.mean(jnp.exp(algo_state.params.actor["log_std"])),
            "TotalEnvSteps": ((carry.epoch + 1) * a.steps_per_epoch).astype(jnp.float32),
            "Value/reward": jnp.mean(v_r),
        }
        if a.use_cost:
            metrics["Value/cost"] = jnp.mean(v_c)
        metrics.update(m)
        metrics["Metrics/EpisodesFinished"] = (window.count - carry.window.count).astype(jnp.float32)
        if traj.delta is not None:  # interventions of the epoch and their mean |a - a_RL|
            n = jnp.sum(traj.delta > 0)
            metrics["Shield/Interventions"] = n
            metrics["Shield/MeanAbsDelta"] = jnp.sum(traj.delta) / jnp.where(n > 0, n, jnp.nan)
        new = TrainCarry(algo_state, norms, window, key, carry.epoch + 1)
        return new, {k: jnp.asarray(v, jnp.float32) for k, v in metrics.items()}

    # ------------------------------------------------------------------ all seeds
    def init(self, seeds: list[int] | tuple[int, ...]) -> TrainCarry:
        keys = jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])
        return _jit_init(self, keys)

    def epoch(self, carry: TrainCarry) -> tuple[TrainCarry, dict]:
        """One epoch of every seed (the carry is donated: do not reuse the argument)."""
        if self.action_filter is None:
            return _jit_epoch(self, carry)
        return _jit_epoch_filtered(self, carry, self.filter_data)

    # Engines with equal (cfg, env, env_params) share compiled functions (jit caches on the
    # static argument's hash).
    def _static_key(self) -> tuple:
        return (self.cfg, type(self.env), self.env_params, self.action_filter)

    def __hash__(self) -> int:
        return hash(self._static_key())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Engine) and self._static_key() == other._static_key()

    def columns(self, metric_keys: list[str]) -> list[str]:
        """progress.csv header: OmniSafe's order, time columns, then the algorithm's own keys.

        (A jitted function returns its dict sorted by key, so the order is rebuilt here:
        ``key, key/Min, key/Max, key/Std`` as OmniSafe's ``min_and_max``, ``key/Delta`` after
        every ``Loss/*`` key.)
        """
        have = set(metric_keys) | {f"{k}/Delta" for k in metric_keys if k.startswith("Loss/")}
        cols = [c for c in BASE_COLUMNS if c in have]
        cols += list(TIME_COLUMNS)
        suffixes = ("/Min", "/Max", "/Std", "/Delta")
        bases = [k for k in metric_keys if not k.endswith(suffixes) and k not in cols]
        bases.sort(key=lambda k: (k == "Metrics/EpisodesFinished", k))
        for k in bases:
            for c in (k, *(k + s for s in suffixes)):
                if c in have and c not in cols:
                    cols.append(c)
        cols += [k for k in sorted(have) if k not in cols]
        return cols


@functools.partial(jax.jit, static_argnums=0)
def _jit_init(engine: Engine, keys: Array) -> TrainCarry:
    return jax.vmap(engine._init_one)(keys)


@functools.partial(jax.jit, static_argnums=0, donate_argnums=1)
def _jit_epoch(engine: Engine, carry: TrainCarry) -> tuple[TrainCarry, dict]:
    return jax.vmap(engine._epoch_one)(carry)


@functools.partial(jax.jit, static_argnums=0, donate_argnums=1)
def _jit_epoch_filtered(engine: Engine, carry: TrainCarry, filter_data: Any) -> tuple[TrainCarry, dict]:
    return jax.vmap(engine._epoch_one, in_axes=(0, None))(carry, filter_data)
