"""Reference outputs of OmniSafe 0.5.0's own code on given inputs (run inside .venv-omnisafe).

    .venv-omnisafe/bin/python tests/omnisafe_golden.py IN.npz OUT.npz

Used by tests/test_algos_vs_omnisafe.py, which writes IN.npz, runs this script and compares
OUT.npz with exotherm's JAX implementation.  OmniSafe's classes are called as they are,
with a minimal stand-in for ``self`` (config, actor, logger) instead of a whole training
setup: ``Lagrange``, ``PIDLagrangian``, ``conjugate_gradients``, ``CPO._update_actor``,
``PCPO._update_actor``, ``FOCOPS._loss_pi`` and ``P3O``'s actor loss, with gradients;
``PPO._loss_pi`` with its gradient; ``OnPolicyBuffer.finish_path`` (GAE, value targets,
discounted returns) over an epoch cut into paths; ``Normalizer`` over observation, reward and
cost sequences.
Not collected by pytest (no ``test_`` prefix); needs torch and omnisafe.
"""

from __future__ import annotations

import sys
from types import SimpleNamespace

import numpy as np
import torch
from gymnasium.spaces import Box
from omnisafe.algorithms.on_policy.base.ppo import PPO
from omnisafe.algorithms.on_policy.first_order.focops import FOCOPS
from omnisafe.algorithms.on_policy.penalty_function.p3o import P3O
from omnisafe.algorithms.on_policy.second_order.cpo import CPO
from omnisafe.algorithms.on_policy.second_order.pcpo import PCPO
from omnisafe.common.buffer.onpolicy_buffer import OnPolicyBuffer
from omnisafe.common.lagrange import Lagrange
from omnisafe.common.normalizer import Normalizer
from omnisafe.common.pid_lagrange import PIDLagrangian
from omnisafe.models.actor.gaussian_learning_actor import GaussianLearningActor
from omnisafe.utils.math import conjugate_gradients


class _Logger:
    def __init__(self, ep_cost: float = float("nan")):
        self.ep_cost = ep_cost
        self.stored: dict[str, list] = {}

    def store(self, data: dict) -> None:
        for k, v in data.items():
            self.stored.setdefault(k, []).append(v)

    def log(self, *args, **kwargs) -> None:
        pass

    def get_stats(self, key: str):
        assert key == "Metrics/EpCost"
        return (self.ep_cost,)


def _actor(inp: dict, prefix: str, obs_dim: int, act_dim: int) -> GaussianLearningActor:
    """A GaussianLearningActor with the weights given in exotherm's layout ({w: (in, out), b})."""
    n_layers = int(inp[f"{prefix}n_layers"])
    hidden = [int(inp[f"{prefix}w{i}"].shape[1]) for i in range(n_layers - 1)]
    actor = GaussianLearningActor(Box(-np.inf, np.inf, (obs_dim,)), Box(-1.0, 1.0, (act_dim,)), hidden,
                                  activation=str(inp["activation"]))
    linears = [m for m in actor.mean if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for i, lin in enumerate(linears):
            lin.weight.copy_(torch.as_tensor(inp[f"{prefix}w{i}"]).T)
            lin.bias.copy_(torch.as_tensor(inp[f"{prefix}b{i}"]))
        actor.log_std.copy_(torch.as_tensor(inp[f"{prefix}log_std"]))
    return actor


def _export(actor: GaussianLearningActor, out: dict, prefix: str) -> None:
    linears = [m for m in actor.mean if isinstance(m, torch.nn.Linear)]
    for i, lin in enumerate(linears):
        out[f"{prefix}w{i}"] = lin.weight.detach().numpy().T.copy()
        out[f"{prefix}b{i}"] = lin.bias.detach().numpy().copy()
    out[f"{prefix}log_std"] = actor.log_std.detach().numpy().copy()


def _export_grads(actor: GaussianLearningActor, out: dict, prefix: str) -> None:
    linears = [m for m in actor.mean if isinstance(m, torch.nn.Linear)]
    for i, lin in enumerate(linears):
        out[f"{prefix}gw{i}"] = lin.weight.grad.numpy().T.copy()
        out[f"{prefix}gb{i}"] = lin.bias.grad.numpy().copy()
    out[f"{prefix}glog_std"] = actor.log_std.grad.numpy().copy()


def _t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, np.float32))


def lagrange(inp: dict, out: dict) -> None:
    for name, opt, upper in (("adam", "Adam", None), ("sgd", "SGD", None), ("adam_ub", "Adam", 2.0)):
        lag = Lagrange(cost_limit=80.0, lagrangian_multiplier_init=float(inp["lag_init"]), lambda_lr=0.035,
                       lambda_optimizer=opt, lagrangian_upper_bound=upper)
        seq = []
        for jc in inp["lag_costs"]:
            lag.update_lagrange_multiplier(float(jc))
            seq.append(lag.lagrangian_multiplier.item())
        out[f"lag_{name}"] = np.asarray(seq)


def pid(inp: dict, out: dict) -> None:
    for i, (sum_norm, diff_norm, delay) in enumerate(((True, False, 10), (False, False, 3), (False, True, 2))):
        p = PIDLagrangian(pid_kp=0.1, pid_ki=0.01, pid_kd=0.01, pid_d_delay=delay, pid_delta_p_ema_alpha=0.95,
                          pid_delta_d_ema_alpha=0.95, sum_norm=sum_norm, diff_norm=diff_norm, penalty_max=0.7,
                          lagrangian_multiplier_init=0.001, cost_limit=80.0)
        seq = []
        for jc in inp["lag_costs"]:
            p.pid_update(float(jc))
            seq.append(p.lagrangian_multiplier)
        out[f"pid_{i}"] = np.asarray(seq)


def cg(inp: dict, out: dict) -> None:
    H = _t(inp["cg_H"])
    out["cg_x"] = conjugate_gradients(lambda v: H @ v, _t(inp["cg_b"]), num_steps=15).numpy()


def _second_order(cls, inp: dict, out: dict, tag: str, jc: float) -> None:
    obs_dim, act_dim = inp["obs"].shape[1], inp["act"].shape[1]
    actor = _actor(inp, "a_", obs_dim, act_dim)
    algo = cls.__new__(cls)  # no training setup: only what _update_actor reads
    algo._cfgs = SimpleNamespace(algo_cfgs=SimpleNamespace(
        fvp_sample_freq=int(inp["fvp_sample_freq"]), cg_iters=int(inp["cg_iters"]),
        cg_damping=float(inp["cg_damping"]), target_kl=float(inp["target_kl"]), cost_limit=80.0))
    algo._actor_critic = SimpleNamespace(actor=actor, zero_grad=actor.zero_grad)
    algo._logger = _Logger(jc)
    algo._device = torch.device("cpu")
    algo._update_actor(_t(inp["obs"]), _t(inp["act"]), _t(inp["logp"]), _t(inp["adv_r"]), _t(inp["adv_c"]))
    _export(actor, out, f"{tag}_")
    for key in ("Misc/AcceptanceStep", "Misc/OptimCase", "Misc/q", "Misc/r", "Misc/s", "Misc/Lambda_star",
                "Misc/Nu_star", "Loss/Loss_pi"):
        v = algo._logger.stored[key][-1]
        out[f"{tag}_{key}"] = np.asarray(float(v.item() if hasattr(v, "item") else v))


def second_order(inp: dict, out: dict) -> None:
    for j, jc in enumerate(inp["jcs"]):
        _second_order(CPO, inp, out, f"cpo{j}", float(jc))
        _second_order(PCPO, inp, out, f"pcpo{j}", float(jc))


def focops(inp: dict, out: dict) -> None:
    obs_dim, act_dim = inp["obs"].shape[1], inp["act"].shape[1]
    actor = _actor(inp, "a_", obs_dim, act_dim)
    old = _actor(inp, "o_", obs_dim, act_dim)
    mb = slice(0, int(inp["mb"]))
    obs = _t(inp["obs"][mb])
    with torch.no_grad():
        p = old(obs)
    algo = FOCOPS.__new__(FOCOPS)
    algo._cfgs = SimpleNamespace(algo_cfgs=SimpleNamespace(focops_lam=1.5, focops_eta=float(inp["focops_eta"]),
                                                           entropy_coef=0.01))
    algo._actor_critic = SimpleNamespace(actor=actor)
    algo._logger = _Logger()
    algo._p_dist = torch.distributions.Normal(p.mean, p.stddev)
    nu = float(inp["nu"])
    adv = (_t(inp["adv_r"][mb]) - nu * _t(inp["adv_c"][mb])) / (1 + nu)
    loss = algo._loss_pi(obs, _t(inp["act"][mb]), _t(inp["logp_fo"][mb]), adv)
    loss.backward()
    out["focops_loss"] = np.asarray(loss.item())
    _export_grads(actor, out, "focops_")


def p3o(inp: dict, out: dict) -> None:
    obs_dim, act_dim = inp["obs"].shape[1], inp["act"].shape[1]
    actor = _actor(inp, "a_", obs_dim, act_dim)
    mb = slice(0, int(inp["mb"]))
    algo = P3O.__new__(P3O)
    algo._cfgs = SimpleNamespace(algo_cfgs=SimpleNamespace(clip=0.15, entropy_coef=0.0, kappa=20.0,
                                                           cost_limit=80.0))
    algo._actor_critic = SimpleNamespace(actor=actor)
    algo._logger = _Logger(float(inp["p3o_jc"]))
    args = (_t(inp["obs"][mb]), _t(inp["act"][mb]), _t(inp["logp_fo"][mb]))
    loss = algo._loss_pi(*args, _t(inp["adv_r"][mb])) + algo._loss_pi_cost(*args, _t(inp["adv_c"][mb]))
    loss.backward()
    out["p3o_loss"] = np.asarray(loss.item())
    _export_grads(actor, out, "p3o_")


def ppo(inp: dict, out: dict) -> None:
    """``PPO._loss_pi`` (clipped surrogate minus the entropy bonus) and its gradient."""
    obs_dim, act_dim = inp["obs"].shape[1], inp["act"].shape[1]
    actor = _actor(inp, "a_", obs_dim, act_dim)
    mb = slice(0, int(inp["mb"]))
    algo = PPO.__new__(PPO)
    algo._cfgs = SimpleNamespace(algo_cfgs=SimpleNamespace(clip=float(inp["ppo_clip"]),
                                                           entropy_coef=float(inp["ppo_entropy_coef"])))
    algo._actor_critic = SimpleNamespace(actor=actor)
    algo._logger = _Logger()
    loss = algo._loss_pi(_t(inp["obs"][mb]), _t(inp["act"][mb]), _t(inp["logp_fo"][mb]), _t(inp["adv_r"][mb]))
    loss.backward()
    out["ppo_loss"] = np.asarray(loss.item())
    _export_grads(actor, out, "ppo_")


def gae(inp: dict, out: dict) -> None:
    """``OnPolicyBuffer``: one epoch stored step by step, ``finish_path`` at every path end."""
    n = len(inp["gae_reward"])
    buf = OnPolicyBuffer(Box(-np.inf, np.inf, (1,)), Box(-1.0, 1.0, (1,)), n, gamma=float(inp["gae_gamma"]),
                         lam=float(inp["gae_lam"]), lam_c=float(inp["gae_lam_c"]), advantage_estimator="gae")
    for t in range(n):
        buf.store(obs=torch.zeros(1), act=torch.zeros(1), reward=_t(inp["gae_reward"][t]),
                  cost=_t(inp["gae_cost"][t]), value_r=_t(inp["gae_value_r"][t]),
                  value_c=_t(inp["gae_value_c"][t]), logp=torch.zeros(()))
        if inp["gae_path_end"][t]:
            buf.finish_path(_t(inp["gae_boot_r"][t : t + 1]), _t(inp["gae_boot_c"][t : t + 1]))
    for key in ("adv_r", "target_value_r", "discounted_ret", "adv_c", "target_value_c"):
        out[f"gae_{key}"] = buf.data[key].numpy().copy()


def normalizer(inp: dict, out: dict) -> None:
    """``Normalizer(shape, clip=5).normalize`` sample by sample, as OmniSafe's env wrappers call it."""
    for name, shape in (("obs", (inp["norm_obs"].shape[1],)), ("reward", ()), ("cost", ())):
        norm = Normalizer(shape, clip=5)
        out[f"norm_{name}"] = np.stack([norm.normalize(_t(x)).numpy() for x in inp[f"norm_{name}"]])


def main(src: str, dst: str) -> None:
    torch.set_num_threads(1)
    inp = dict(np.load(src, allow_pickle=False))
    out: dict = {}
    for part in (lagrange, pid, cg, second_order, focops, p3o, ppo, gae, normalizer):
        part(inp, out)
    np.savez(dst, **out)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
