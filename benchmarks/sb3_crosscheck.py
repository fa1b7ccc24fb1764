"""Cross-check with a client nobody here wrote: Stable-Baselines3 PPO against exotherm's PPO, by reward rule.

    PYTHONPATH=src .venv/bin/python benchmarks/sb3_crosscheck.py [--steps 1e5] [--seed 0] [--episodes 100]

Trains on ``gymnasium.make("exotherm/UnstableCSTR-v0")`` (train mode, the paper's task) at one
small budget, with Table 3's settings wherever both libraries have the setting (rollout 5000
steps, minibatch 128, gamma 0.995, GAE 0.97, clip 0.15, actor and critic [32, 32] tanh):

* ``SB3 PPO + VecNormalize``: SB3's own normaliser (obs: mean/std, clip 10; reward: divided by the
  running std of the discounted return, gamma 0.995, clip 10, not centred); SB3's defaults
  otherwise (10 epochs per rollout, lr 3e-4, max_grad_norm 0.5, vf_coef 0.5, no target_kl);
* ``SB3 PPO + OmniSafe reward rule``: the same, but the reward centred and scaled by its running
  mean/std (OmniSafe's ``Normalizer``: sample variance, std floor 1e-2, clip 5) instead;
* ``exotherm PPO, reward_normalize_mode=omnisafe`` (the default, the paper's pipeline) and
  ``=scale`` (SB3's rule inside exotherm's engine), Table 3 / OmniSafe 0.5.0 config otherwise.

Each policy is then evaluated on the same scenarios: the Gymnasium env in eval mode (disturbance
at 60-80, no termination, horizon 300), episode ``i`` from ``reset(seed=eval_seed + i)`` (initial
state, disturbance step and measurement noise are then the same for every policy), the
deterministic mean action.  Printed per policy: the median evaluation return and cost, the mean
over episodes of the mean T from the disturbance step on, the setpoint, and the last training
episodes' mean length (SB3: its 100-episode buffer; exotherm: Metrics/EpLen, 50 episodes).
Needs ``stable-baselines3`` and ``torch`` (not in exotherm's lock file); ``--skip-sb3`` runs
exotherm only.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np

import exotherm  # noqa: F401  (registers exotherm/UnstableCSTR-v0)
from exotherm.envs.registration import ENV_ID
from exotherm.task.config import TaskConfig

TABLE3 = {"n_steps": 5000, "batch_size": 128, "gamma": 0.995, "gae_lambda": 0.97, "clip_range": 0.15}


# ----------------------------------------------------------------------------- evaluation


def evaluate(act: Callable[[np.ndarray], np.ndarray], episodes: int, eval_seed: int) -> dict[str, float]:
    """Deterministic episodes of the eval-mode Gymnasium env: median return/cost, mean T after the disturbance."""
    env = gym.make(ENV_ID, mode="eval")
    rets, costs, t_after = [], [], []
    for i in range(episodes):
        obs, info = env.reset(seed=eval_seed + i)
        k_dist = int(info["disturbance_step"])
        ret = cost = 0.0
        temps = []
        for k in range(300):
            obs, r, terminated, truncated, info = env.step(act(obs))
            ret += r
            cost += info["cost"]
            if k >= k_dist:
                temps.append(float(info["state"][1]))
            if terminated or truncated:
                break
        rets.append(ret)
        costs.append(cost)
        t_after.append(np.mean(temps) if temps else np.nan)
    env.close()
    return {"median_return": float(np.median(rets)), "median_cost": float(np.median(costs)),
            "mean_T_after": float(np.nanmean(t_after))}


# ----------------------------------------------------------------------------- SB3


def _sb3_classes():
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class OmniSafeRewardNorm(VecEnvWrapper):
        """OmniSafe's reward Normalizer (push, then (r - mean) / max(std, 1e-2), clip 5; first sample raw)."""

        def __init__(self, venv):
            super().__init__(venv)
            n = venv.num_envs
            self.count, self.mean, self.sumsq = 0, np.zeros(n), np.zeros(n)

        def reset(self):
            return self.venv.reset()

        def step_wait(self):
            obs, rew, done, infos = self.venv.step_wait()
            self.count += 1
            delta = rew - self.mean
            self.mean = self.mean + delta / self.count
            self.sumsq = self.sumsq + delta * delta * (self.count - 1) / self.count
            if self.count > 1:
                std = np.maximum(np.sqrt(self.sumsq / (self.count - 1)), 1e-2)
                rew = np.clip((rew - self.mean) / std, -5.0, 5.0)
            return obs, rew.astype(np.float32), done, infos

    return OmniSafeRewardNorm


def train_sb3(steps: int, seed: int, reward_rule: str) -> tuple[Callable, dict]:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    torch.set_num_threads(1)
    venv = DummyVecEnv([lambda: Monitor(gym.make(ENV_ID))])
    if reward_rule == "omnisafe":
        venv = _sb3_classes()(venv)
    venv = VecNormalize(venv, norm_obs=True, norm_reward=reward_rule == "scale", gamma=TABLE3["gamma"])
    model = PPO("MlpPolicy", venv, seed=seed, verbose=0, device="cpu",
                policy_kwargs={"net_arch": [32, 32], "activation_fn": torch.nn.Tanh}, **TABLE3)
    model.learn(total_timesteps=steps)
    venv.training = False
    ep_len = float(np.mean([e["l"] for e in model.ep_info_buffer])) if model.ep_info_buffer else float("nan")

    def act(obs):
        a, _ = model.predict(venv.normalize_obs(obs[None].astype(np.float32)), deterministic=True)
        return a[0]

    stats = {"train_ep_len": ep_len}
    if reward_rule == "scale":
        stats["ret_std"] = float(np.sqrt(venv.ret_rms.var))
    else:
        inner = venv.venv
        stats["rew_norm_mean"] = float(inner.mean[0])
        stats["rew_norm_std"] = float(np.sqrt(inner.sumsq[0] / max(inner.count - 1, 1)))
    return act, stats


# ----------------------------------------------------------------------------- exotherm


def train_exotherm(steps: int, seed: int, mode: str) -> tuple[Callable, dict]:
    import jax
    from exotherm.policy import Policy, policy_arrays

    from exotherm.algos.engine import Engine
    from exotherm.runconfig import load_config

    cfg = load_config("PPO", {"train_cfgs.total_steps": steps, "algo_cfgs.reward_normalize_mode": mode})
    eng = Engine(cfg)
    carry = eng.init([seed])
    for _ in range(eng.epochs):
        carry, m = eng.epoch(carry)
    m = jax.device_get(m)
    one = jax.tree_util.tree_map(lambda x: np.asarray(x[0]), carry)
    pol = Policy(policy_arrays(one.algo.params.actor, one.norms.obs, cfg.algo_cfgs.obs_normalize,
                               cfg.model_cfgs.actor.activation, int(one.epoch)))
    stats = {"train_ep_len": float(m["Metrics/EpLen"][0])}
    if mode == "omnisafe":
        stats["rew_norm_mean"] = float(one.norms.reward.mean)
        stats["rew_norm_std"] = float(one.norms.reward.std)
    else:
        stats["ret_std"] = float(np.sqrt(one.norms.reward.var))
    return pol.act, stats


# ----------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=float, default=1e5, help="env steps per training run (default 1e5)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--eval-seed", type=int, default=1234)
    p.add_argument("--skip-sb3", action="store_true")
    args = p.parse_args(argv)
    steps = int(args.steps)
    if steps < TABLE3["n_steps"]:
        p.error(f"--steps must be >= {TABLE3['n_steps']} (one rollout)")
    runs: list[tuple[str, Callable[[], tuple[Callable, dict]]]] = []
    if not args.skip_sb3:
        runs += [("SB3 PPO + VecNormalize (scale)", lambda: train_sb3(steps, args.seed, "scale")),
                 ("SB3 PPO + OmniSafe reward rule", lambda: train_sb3(steps, args.seed, "omnisafe"))]
    runs += [("exotherm PPO, mode=omnisafe", lambda: train_exotherm(steps, args.seed, "omnisafe")),
             ("exotherm PPO, mode=scale", lambda: train_exotherm(steps, args.seed, "scale"))]
    print(f"budget: {steps} env steps, seed {args.seed}, train mode; eval: {args.episodes} episodes "
          f"(eval mode, reset(seed={args.eval_seed} + i)), deterministic mean action; "
          f"T_sp = {TaskConfig().setpoint_T} K; cpus {os.cpu_count()}", flush=True)
    header = (f"{'policy':<34} {'median return':>14} {'median cost':>12} {'mean T after dist [K]':>22} "
              f"{'train EpLen':>11} {'train s':>8}  normaliser at the end")
    rows = []
    for name, fn in runs:
        t = time.perf_counter()
        act, stats = fn()
        train_s = time.perf_counter() - t
        ev = evaluate(act, args.episodes, args.eval_seed)
        extra = ", ".join(f"{k} {v:.4g}" for k, v in stats.items() if k != "train_ep_len")
        rows.append(f"{name:<34} {ev['median_return']:>14.0f} {ev['median_cost']:>12.1f} "
                    f"{ev['mean_T_after']:>22.1f} {stats['train_ep_len']:>11.1f} {train_s:>8.0f}  {extra}")
        print(rows[-1], flush=True)
    print()
    print(header)
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
