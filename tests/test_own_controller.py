"""A user's controller through ``exotherm evaluate --controller`` and ``evaluate_own``: the rows of the
built-in ones (report, gap to the DP, safety wrappers, robustness), and one-line errors."""

from __future__ import annotations

import textwrap

import numpy as np
import pandas as pd
import pytest

from exotherm.cli import main
from exotherm.evaluation import catalogue as cat
from exotherm.oracle.grid import Resolution

TINY = Resolution(n_ca=11, dT=4.0, dT_hot=12.0, n_actions=5)

MODULE = '''
import numpy as np


class Cool:
    """Full cooling above 362 K, else the PI's steady action: an honest, crude controller."""

    def __init__(self):
        self.resets = 0

    def reset(self):
        self.resets += 1

    def act(self, obs):
        return np.array([-1.0 if obs[1] > 362.0 else 0.2])


def make():
    return Cool()


def make_callable():
    return lambda obs: -0.5


def raises():
    class Bad:
        def act(self, obs):
            if obs[1] > 0 and getattr(self, "n", 0) >= 3:
                raise RuntimeError("boom")
            self.n = getattr(self, "n", 0) + 1
            return 0.0
    return Bad()


def wrong_shape():
    return lambda obs: np.zeros(2)


def nan_action():
    return lambda obs: float("nan")
'''


@pytest.fixture
def mymod(tmp_path, monkeypatch):
    (tmp_path / "mymod.py").write_text(textwrap.dedent(MODULE))
    monkeypatch.syspath_prepend(str(tmp_path))
    return "mymod"


def _episodes(folder):
    return pd.read_parquet(folder / "eval" / "episodes.parquet")


@pytest.mark.slow  # a DP on a tiny grid / torch, 2000 PPO steps and a report: a minute on a busy machine
def test_the_gap_to_the_dp_is_against_its_reward_optimal_policy_on_the_same_scenarios(tmp_path, mymod):
    from exotherm.experiments.oracle import run_oracle
    from exotherm.experiments.own import evaluate_own

    oracle = tmp_path / "oracle"
    run_oracle("lagrangian", "eval", oracle, lambdas=[1.0], resolution=TINY, rollouts=0)
    res = evaluate_own(f"{mymod}:make", tmp_path / "study", name="mine", episodes=2, oracle=oracle)
    dp, mine = _episodes(tmp_path / "study" / "DP-reward"), res.episodes
    assert len(dp) == 2 and set(mine.algo) == {"mine"}
    assert res.gap_dp_pct["mine"] == pytest.approx(
        100 * (dp["return"].mean() - mine["return"].mean()) / abs(dp["return"].mean()))


def test_a_module_controller_and_a_callable_are_rows_of_the_report(tmp_path, mymod, capsys):
    study = tmp_path / "study"
    assert main(["evaluate", "--controller", f"{mymod}:make", "--out", str(study), "--episodes", "3"]) == 0
    assert main(["evaluate", "--controller", f"{mymod}:make_callable", "--name", "half-cool", "--out", str(study),
                 "--episodes", "3"]) == 0
    eps = _episodes(study / "make")
    assert len(eps) == 3 and set(eps.algo) == {"make"} and np.isfinite(eps["return"]).all()
    assert set(_episodes(study / "half-cool").algo) == {"half-cool"}
    assert main(["report", str(study), "--out", str(tmp_path / "report"), "--reps", "20"]) == 0
    table5 = (tmp_path / "report" / "table5_evaluation.md").read_text()
    assert "make" in table5 and "half-cool" in table5


@pytest.mark.slow  # the filter's and the shield's DP sets on the default grid (minutes of CPU without the cache)
def test_evaluate_own_gives_the_gap_to_the_dp_and_the_wrapped_rows(tmp_path, mymod):
    from exotherm.experiments.oracle import run_oracle
    from exotherm.experiments.own import evaluate_own
    from exotherm.reports.frontier import dp_gap_pct

    oracle = tmp_path / "oracle"
    run_oracle("lagrangian", "eval", oracle, lambdas=[1.0], resolution=TINY, rollouts=0)
    res = evaluate_own(f"{mymod}:make", tmp_path / "study", name="mine", episodes=2, oracle=oracle,
                       safety_filter=True, shield=True)
    assert set(res.episodes.algo) == {"mine", "mine+filter", "mine+shield"}
    dp = _episodes(tmp_path / "study" / "DP-reward")
    mine = res.episodes[res.episodes.algo == "mine"]
    assert res.gap_dp_pct["mine"] == pytest.approx(dp_gap_pct(dp, mine))
    assert res.gap_dp_pct["mine"] == pytest.approx(
        100 * (dp["return"].mean() - mine["return"].mean()) / abs(dp["return"].mean()))
    assert (res.episodes.loc[res.episodes.algo == "mine+filter", "interventions"] >= 0).all()
    # behind a safety layer every row carries the DP's verdict: avoidable steps are steps above T_hard in
    # scenarios some controller can save, the same scenarios for every row
    eps = res.episodes
    assert eps["avoidable_hard_violations"].notna().all()
    assert (eps.avoidable_hard_violations == eps.hard_violations.where(eps.saveable, 0)).all()
    assert eps.groupby("episode").saveable.nunique().eq(1).all()


def test_an_object_from_python_is_evaluated_like_a_spec(tmp_path):
    from exotherm.experiments.own import evaluate_own

    class Steady:
        name = "steady"

        def act(self, obs):
            return 0.0

    a = evaluate_own(Steady(), tmp_path / "a", episodes=2)
    b = evaluate_own(lambda obs: 0.0, tmp_path / "b", name="steady", episodes=2)
    cols = ["episode", "return", "cost", "violations"]
    pd.testing.assert_frame_equal(a.episodes[cols], b.episodes[cols])


@pytest.mark.parametrize("factory, message", [
    ("raises", "episode 0, step 3: act raised RuntimeError: boom"),
    ("wrong_shape", "episode 0, step 0: the action must be one number (shape () or (1,)), got shape (2,)"),
    ("nan_action", "episode 0, step 0: the action is not finite: nan"),
    ("missing", "mymod has no callable missing"),
])
def test_a_broken_controller_is_one_line_with_episode_and_step(tmp_path, mymod, capsys, factory, message):
    assert main(["evaluate", "--controller", f"{mymod}:{factory}", "--out", str(tmp_path / "s"),
                 "--episodes", "2"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_bad_controller_arguments_are_one_line(tmp_path, capsys):
    assert main(["evaluate", "--controller", "no-colon", "--out", str(tmp_path)]) == 2
    assert "give MODULE:FACTORY" in capsys.readouterr().err
    assert main(["evaluate", "--controller", str(tmp_path / "x.zip"), "--out", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["evaluate", "--controller", "a:b"]) == 2
    assert "--out" in capsys.readouterr().err
    assert main(["evaluate"]) == 2


@pytest.mark.slow  # a DP on a tiny grid / torch, 2000 PPO steps and a report: a minute on a busy machine
def test_an_sb3_model_trained_for_2000_steps_is_a_row_of_the_report(tmp_path):
    import gymnasium as gym
    import stable_baselines3 as sb3
    import torch

    import exotherm

    torch.set_num_threads(1)
    model = sb3.PPO("MlpPolicy", gym.make(exotherm.ENV_ID), n_steps=500, batch_size=100, n_epochs=2, seed=0,
                    device="cpu", verbose=0)
    model.learn(total_timesteps=2000)
    path = tmp_path / "sb3-ppo.zip"
    model.save(path)
    study = tmp_path / "study"
    assert main(["evaluate", "--controller", str(path), "--out", str(study), "--episodes", "3"]) == 0
    eps = _episodes(study / "sb3-ppo")
    obs = np.array([0.5, 360.0, 0.0], np.float32)
    ctrl = cat.Own("sb3-ppo", str(path)).build_python(exotherm.CSTRParams(), exotherm.TaskConfig(mode="eval"))
    assert float(ctrl.act(obs)[0]) == pytest.approx(float(model.predict(obs, deterministic=True)[0][0]), abs=1e-6)
    assert len(eps) == 3 and np.isfinite(eps["return"]).all()
    assert main(["report", str(study), "--out", str(tmp_path / "report"), "--reps", "20"]) == 0
    assert "sb3-ppo" in (tmp_path / "report" / "table5_evaluation.md").read_text()


@pytest.mark.slow  # the filter's DP set, as above
def test_an_own_controller_joins_the_robustness_suite(tmp_path, mymod):
    from exotherm.experiments.robustness import run_robustness

    spec = {"episodes": 2, "controllers": {"runs": False, "pi": True, "own": [f"{mymod}:make"], "filter": ["make"]},
            "perturbations": [{"kind": "UA", "values": [-20]}]}
    res = run_robustness(spec, out=tmp_path / "rob", progress=False, write_summary=False)
    assert not res.failed and res.done == 6  # 2 points x (PI, make, make+filter)
    df = pd.read_parquet(tmp_path / "rob" / "points" / "UA=-20" / "make+filter.parquet")
    assert len(df) == 2 and set(df.controller) == {"make+filter"}
