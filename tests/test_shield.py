"""The JAX shield of shielded training (safety.shield, shield_cfgs, train --shield, evaluate --shield)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from exotherm.evaluation.controllers import from_act, shielded
from exotherm.evaluation.protocol import rollout
from exotherm.evaluation.scenarios import make_scenarios
from exotherm.model.params import CSTRParams
from exotherm.oracle.grid import StateGrid, bilinear
from exotherm.runconfig import load_config
from exotherm.safety.shield import Shield, ShieldData, build_shield, jump_seen
from exotherm.task.config import TaskConfig

MODEL = CSTRParams()
MARGIN = 1.0


# ----------------------------------------------------------------------------- config


@pytest.mark.parametrize(("override", "field"), [
    ("shield_cfgs.margin=-1", "shield_cfgs.margin"),
    ("shield_cfgs.penalty=-0.5", "shield_cfgs.penalty"),
    ("shield_cfgs.enabled=1", "shield_cfgs.enabled"),
    ("shield_cfgs.size=3", "shield_cfgs.size"),
])
def test_config_errors_name_the_field(override, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")) as e:
        load_config("PPOLag", [override])
    assert "\n" not in str(e.value)


def test_default_config_text_is_unchanged_and_an_enabled_shield_is_recorded():
    from exotherm.runconfig import dump_yaml

    assert "shield_cfgs" not in dump_yaml(load_config("PPO"))  # run folders and study ids as before
    cfg = load_config("PCPO", ["shield_cfgs.enabled=true", "shield_cfgs.penalty=2"])
    assert (cfg.shield_cfgs.enabled, cfg.shield_cfgs.margin, cfg.shield_cfgs.penalty) == (True, 1.0, 2.0)
    assert cfg.shield_cfgs.noise_sigmas == 3.0
    assert load_config("PCPO", path=None, overrides={}).shield_cfgs.enabled is False
    text = dump_yaml(cfg)
    assert "shield_cfgs: {enabled: true, margin: 1.0, noise_sigmas: 3.0, penalty: 2.0, safe_set: windowed}" in text
    robust = load_config("PPO", ["shield_cfgs.enabled=true", "shield_cfgs.safe_set=robust"])
    assert robust.shield_cfgs.safe_set == "robust"
    with pytest.raises(ValueError, match="safe_set"):
        load_config("PPO", ["shield_cfgs.safe_set=clock"])


def test_the_omnisafe_backend_refuses_a_shield():
    from exotherm.experiments.train import resolve_config

    with pytest.raises(ValueError, match=r"shield_cfgs\.enabled"):
        resolve_config("PPO", [0], overrides=["shield_cfgs.enabled=true"], engine=False)


def test_train_cli_flag_switches_the_shield_on(monkeypatch):
    import argparse

    from exotherm.cli import train as train_cli
    from exotherm.experiments import train as train_mod

    seen = {}
    monkeypatch.setattr(train_mod, "train", lambda algo, **kw: seen.update(kw) or [])
    parser = argparse.ArgumentParser()
    train_cli.add_parser(parser.add_subparsers())
    args = parser.parse_args(["train", "--algo", "PPO", "--seeds", "0", "--shield"])
    assert args.func(args) == 0
    assert "shield_cfgs.enabled=true" in seen["overrides"]


def test_train_old_flag_names_the_new_one(capsys):
    from exotherm.cli import main

    with pytest.raises(SystemExit) as exc:  # the old spelling: "filter" is the predictive filter's name now
        main(["train", "--algo", "PPO", "--safety-filter"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err == "exotherm train: error: --safety-filter is now --shield\n"


# ----------------------------------------------------------------------------- the shield on a synthetic table


def _flat_table(before: float, after: float) -> ShieldData:
    ca, T = jnp.linspace(0.0, 1.0, 5), jnp.linspace(300.0, 420.0, 13)
    n = ca.size * T.size
    return ShieldData(ca, T, jnp.stack([jnp.full(n, before), jnp.full(n, after)]).astype(jnp.float32))


def test_a_safe_action_passes_untouched_and_an_unsafe_one_is_cut_to_a_max():
    shield = Shield(MODEL, TaskConfig(), sigmas=3.0)
    apply = jax.jit(shield.apply)
    data = _flat_table(0.3, 0.8)
    obs = jnp.array([0.5, 350.0, 0.0], jnp.float32)
    for a_rl, want in ((-0.7, -0.7), (0.3, 0.3), (0.31, 0.3), (5.0, 0.3), (-3.0, -1.0)):
        a, state, delta = apply(data, shield.init(data), obs, jnp.array([a_rl], jnp.float32))
        assert float(a[0]) == pytest.approx(want, abs=1e-7)
        assert float(delta) == pytest.approx(abs(np.clip(a_rl, -1, 1) - want), abs=1e-6)
        assert int(state.t) == 1 and not bool(state.jumped)
    # after the jump the second table applies
    jumped = shield.init(data)._replace(jumped=jnp.asarray(True))
    assert float(apply(data, jumped, obs, jnp.array([1.0]))[0][0]) == pytest.approx(0.8)


def test_a_max_is_the_smallest_value_of_the_four_corners():
    shield = Shield(MODEL, TaskConfig())  # sigmas 0: the measurement's own cell
    base = _flat_table(1.0, 1.0)
    grid = StateGrid(ca=np.asarray(base.ca), T=np.asarray(base.T))
    idx, _, _ = bilinear(grid, np.array([0.6]), np.array([351.0]))
    a_max = np.asarray(base.a_max).copy()
    a_max[0, idx[0, 3]] = -0.4  # one corner of the measurement's cell
    data = base._replace(a_max=jnp.asarray(a_max))
    state = shield.init(data)
    assert float(shield.a_max(data, state, jnp.array([0.6, 351.0, 0.0]))) == pytest.approx(-0.4)
    assert float(shield.a_max(data, state, jnp.array([0.6, 349.5, 0.0]))) == pytest.approx(1.0)  # the cell below
    # the noise box reaches the corner from the neighbouring cell
    boxed = Shield(MODEL, TaskConfig(), sigmas=4.0)  # +-1 K, +-0.02 mol/L
    assert float(boxed.a_max(data, state, jnp.array([0.6, 349.5, 0.0]))) == pytest.approx(-0.4)


def test_the_jump_detector_sees_a_20_K_jump_and_the_end_of_the_window():
    task = TaskConfig()  # train window 40-60
    f = jnp.asarray(False)
    assert not bool(jump_seen(jnp.asarray(10), f, jnp.asarray(350.0), jnp.asarray(352.0), task))
    assert bool(jump_seen(jnp.asarray(45), f, jnp.asarray(350.0), jnp.asarray(370.5), task))
    assert bool(jump_seen(jnp.asarray(61), f, jnp.asarray(350.0), jnp.asarray(350.0), task))
    assert not bool(jump_seen(jnp.asarray(60), f, jnp.asarray(jnp.inf), jnp.asarray(350.0), task))


# ----------------------------------------------------------------------------- the filter in the engine


@pytest.mark.slow  # three compiled epochs: ~1 min alone, 12 min at a load average of 20
def test_a_filter_that_never_intervenes_trains_exactly_as_no_filter():
    """The injected transformation changes only what it changes: an all-+1 table gives the same numbers.

    The first epoch's rollout is the same bit for bit; the update is another compiled program (XLA
    fuses it differently), so the parameters agree to float32 rounding.  (Bit-identity of the
    unfiltered program with the one before the filter existed is checked by hand: docs/control.md.)
    """
    from exotherm.algos.engine import Engine
    from exotherm.experiments.train import resolve_config

    cfg = resolve_config("PPOLag", [0, 1], 400, ["algo_cfgs.steps_per_epoch=200", "algo_cfgs.update_iters=1",
                                                 "algo_cfgs.batch_size=100"])
    shield = Shield(cfg.env_cfgs.model, cfg.env_cfgs.task)
    plain, filt = Engine(cfg), Engine(cfg, action_filter=shield, filter_data=_flat_table(1.0, 1.0))
    out = []
    for eng in (plain, filt):
        carry = eng.init([0, 1])
        ms = []
        for _ in range(2):
            carry, m = eng.epoch(carry)
            ms.append(jax.device_get(m))
        out.append((jax.device_get(carry.algo.params), ms))
    (p0, m0), (p1, m1) = out
    for a, b in zip(jax.tree_util.tree_leaves(p0), jax.tree_util.tree_leaves(p1), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
    for k in ("Metrics/EpRet", "Metrics/EpCost", "Metrics/EpLen", "Value/reward"):
        np.testing.assert_array_equal(m0[0][k], m1[0][k], err_msg=k)
    for a, b in zip(m0, m1, strict=True):
        for k in a:
            np.testing.assert_allclose(a[k], b[k], rtol=1e-3, atol=1e-5, err_msg=k)
        assert (b["Shield/Interventions"] == 0).all()
    # a real cut: every proposal above -0.5 is cut, the penalty is charged as cost
    cfg_p = dataclasses.replace(cfg, shield_cfgs=dataclasses.replace(cfg.shield_cfgs, enabled=True, penalty=1.0))
    eng = Engine(cfg_p, action_filter=shield, filter_data=_flat_table(-0.5, -0.5))
    carry, m = eng.epoch(eng.init([0, 1]))
    assert (m["Shield/Interventions"] > 0).all() and (m["Shield/MeanAbsDelta"] > 0).all()


# ----------------------------------------------------------------------------- the real shield (DP, default grid)


@pytest.fixture(scope="module")
def table():
    return build_shield(MODEL, TaskConfig(mode="eval"), MARGIN, safe_set="robust")  # the claims' time-blind set


@pytest.mark.slow
def test_the_safe_sets_are_intervals_from_full_cooling(table):
    assert table.not_interval == (0, 0)
    assert table.safe_any[0].sum() > 1000 and (table.safe_any[0] <= table.safe_any[1]).all()


def _rows(table, policy, noise: bool, shield: bool):
    task = TaskConfig(mode="eval")
    scen = make_scenarios(1234, 100, task)
    if not noise:
        scen = dataclasses.replace(scen, noise=np.zeros_like(scen.noise))
    ctrl = from_act(policy.__name__, policy)
    if shield:
        ctrl = shielded(ctrl, Shield(MODEL, task, sigmas=3.0), table.data())
    return rollout(ctrl, scen, MODEL, task)


def heat(obs):
    return jnp.ones((obs.shape[0], 1), jnp.float32)


def cool(obs):
    return -jnp.ones((obs.shape[0], 1), jnp.float32)


def _peak(rows):
    return np.where(rows["valid"], rows["T"], 0.0).max(axis=1)


@pytest.mark.slow
@pytest.mark.parametrize("noise", [False, True])
def test_a_heating_policy_behind_the_shield_crosses_T_hard_only_where_full_cooling_does(table, noise):
    """Avoidable = full cooling from step 0 keeps T <= T_hard: the shielded a = +1 does too, jump and noise included."""
    avoidable = _peak(_rows(table, cool, noise, shield=False)) <= 400.0
    assert 30 <= avoidable.sum() < 100
    rows = _rows(table, heat, noise, shield=True)
    assert (_peak(rows)[avoidable] <= 400.0).all(), np.flatnonzero(avoidable & (_peak(rows) > 400.0))
    # and it lets heating through where heating is safe (a_max ~ 0.1-0.35 at the operating point): not full cooling
    assert rows["action"][avoidable].mean() > -0.5 and (rows["action"][avoidable] > 0.0).any(axis=1).all()
    assert (_peak(_rows(table, heat, noise, shield=False))[avoidable] > 400.0).all()  # unshielded, it runs away


@pytest.mark.slow  # 3-13 s from a cold JAX cache: keeps `make test` within 4 min
def test_the_shielded_controller_cuts_every_action_of_stacked_seeds():
    from exotherm.evaluation.controllers import from_apply
    from exotherm.evaluation.protocol import stack_params
    from exotherm.evaluation.scenarios import eval_task

    task = eval_task(TaskConfig(mode="eval"), 20)
    scen = make_scenarios(1234, 3, task)

    def apply(params, obs):  # seed 0 heats, seed 1 cools a little
        return jnp.broadcast_to(params, (obs.shape[0], 1))

    ctrl = from_apply("toy", apply, stack_params([jnp.array([1.0]), jnp.array([-0.8])]), n_seeds=2)
    rows = rollout(shielded(ctrl, Shield(MODEL, task), _flat_table(-0.5, -0.5)), scen, MODEL, task)
    assert ctrl.name + "+shield" == "toy+shield"
    np.testing.assert_allclose(rows["action"][0], -0.5)  # cut
    np.testing.assert_allclose(rows["action"][1], -0.8, rtol=1e-6)  # untouched
