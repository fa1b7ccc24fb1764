"""DAgger (exotherm.algos.dagger) through `exotherm train`: it learns, resumes, refuses a foreign oracle,
and `exotherm evaluate` runs its policy (with the jump detector) on the protocol."""

from __future__ import annotations

import numpy as np
import pytest

from exotherm.experiments.checkpoint import latest
from exotherm.experiments.train import train
from exotherm.oracle.grid import Resolution
from exotherm.rundir import layout

SMALL = Resolution(n_ca=11, dT=4.0, dT_hot=10.0, n_actions=9)  # seconds to build
H = 100  # a short episode: the jump (steps 60-80) comes in it


@pytest.fixture(scope="module")
def oracle(tmp_path_factory):
    from exotherm.experiments.oracle import run_oracle

    out = tmp_path_factory.mktemp("dagger") / "oracle"
    run_oracle("reward", "eval", out, overrides={"task.horizon": H}, resolution=SMALL, rollouts=0)
    return out


def _over(oracle, **more):
    return {"algo_cfgs.oracle": str(oracle), "env_cfgs.task.horizon": H, "algo_cfgs.steps_per_epoch": 4 * H,
            "algo_cfgs.update_iters": 40, "algo_cfgs.batch_size": 128, **more}


def _final(run):
    _, path = latest(run)
    z = np.load(path)
    return [z[k] for k in sorted(z.files) if k.startswith("leaf_")]


@pytest.mark.slow
def test_dagger_learns_the_expert(oracle, tmp_path):
    """The on-policy imitation error falls from the untrained network's to below a bound."""
    runs = train("DAgger", seeds=[0, 1], out=tmp_path, total_steps=6 * 4 * H, overrides=_over(oracle),
                 progress=False)
    for run in runs:
        _, rows = layout.read_progress(run / layout.PROGRESS_FILE)
        err = [r["Imitation/ErrorOnPolicy"] for r in rows]
        assert [r["TotalEnvSteps"] for r in rows] == [4 * H * (i + 1) for i in range(6)]
        assert [r["Imitation/Beta"] for r in rows] == [1.0] + [0.0] * 5
        # round 1 is the first the learner drives (fitted on the expert's episodes only): its states are
        # new to it; the aggregate teaches it those, and the error on its own states falls
        assert err[1] > 0.4
        assert max(err[-2:]) < 0.25 and max(err[-2:]) < 0.5 * err[1]
        assert rows[-1]["Imitation/MSE"] < 0.1
        assert layout.is_finished(run)


@pytest.mark.slow
def test_resume_is_bit_identical(oracle, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    train("DAgger", seeds=[0], out=a, total_steps=3 * 4 * H, overrides=_over(oracle), progress=False)
    train("DAgger", seeds=[0], out=b, total_steps=3 * 4 * H, overrides=_over(oracle), progress=False,
          stop_after_epochs=2, csv_every_s=0.0)
    assert not layout.is_finished(b / "DAgger" / "seed-0")
    train("DAgger", seeds=[0], out=b, total_steps=3 * 4 * H, overrides=_over(oracle), progress=False)
    for x, y in zip(_final(a / "DAgger" / "seed-0"), _final(b / "DAgger" / "seed-0"), strict=True):
        np.testing.assert_array_equal(x, y)


def test_refuses_without_an_oracle(tmp_path):
    with pytest.raises(ValueError, match="algo_cfgs.oracle=DIR"):
        train("DAgger", seeds=[0], out=tmp_path, total_steps=10 * 300, progress=False)
    with pytest.raises(ValueError, match="not an oracle folder"):
        train("DAgger", seeds=[0], out=tmp_path, total_steps=10 * 300, progress=False,
              overrides={"algo_cfgs.oracle": str(tmp_path)})
    assert not (tmp_path / "DAgger").exists()


@pytest.mark.slow
def test_refuses_an_oracle_of_another_task(oracle, tmp_path):
    with pytest.raises(ValueError, match="another task or model.*horizon"):
        train("DAgger", seeds=[0], out=tmp_path, total_steps=10 * 300,
              overrides={"algo_cfgs.oracle": str(oracle)}, progress=False)
    with pytest.raises(ValueError, match="another task or model.*the model"):
        train("DAgger", seeds=[0], out=tmp_path, total_steps=4 * H,
              overrides=_over(oracle, **{"env_cfgs.model.UA": 40000.0}), progress=False)
    assert not (tmp_path / "DAgger").exists()


@pytest.mark.slow
def test_evaluate_runs_the_policy_with_its_detector(oracle, tmp_path):
    from exotherm.experiments.evaluate import evaluate_runs
    from exotherm.rundir.policy_file import load_jax_policy, read_policy

    runs = train("DAgger", seeds=[0, 1], out=tmp_path, total_steps=2 * 4 * H, overrides=_over(oracle),
                 progress=False)
    assert bool(read_policy(runs[0])["jump_detector"])
    pol = load_jax_policy(runs[0])
    assert pol.step is not None and pol.obs_dim == 4  # [C_A, T, a_prev, t/H]; the flag is the policy's own
    s = evaluate_runs([tmp_path / "DAgger"], episodes=4, horizon=H, baseline=False, progress=False)
    ep = s.episodes
    assert set(ep.algo) == {"DAgger"} and len(ep) == 8 and np.isfinite(ep["return"]).all()
    # the NumPy policy (what the predictive safety filter wraps) runs the same detector and network
    from exotherm.evaluation import controllers, protocol
    from exotherm.evaluation.scenarios import eval_task, make_scenarios
    from exotherm.rundir.policy_file import load_policy

    info = layout.read_run(runs[0])
    task = eval_task(info.task, H)
    scen = make_scenarios(1234, 4, task)
    r_np = protocol.rollout(controllers.from_numpy_policy("DAgger", load_policy(runs[0])), scen, info.model, task)
    r_jx = protocol.rollout(controllers.JaxController("DAgger", pol.step, pol.params, pol.carry0), scen, info.model,
                            task)
    np.testing.assert_allclose(r_np["T"], r_jx["T"], atol=0.05)  # float64 NumPy plant vs float32 JAX
    assert load_policy(runs[0]).obs_dim == 4
