"""exotherm robustness behind the shield (issue 19): spec keys, rows <name>+shield built for the NOMINAL task
(a disturbance_window point keeps the nominal window), their interventions, and the DP's verdict per point."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from exotherm.cli import main
from exotherm.evaluation import catalogue as cat
from exotherm.evaluation import perturbations as pert
from exotherm.evaluation.controllers import pi_baseline, shielded
from exotherm.evaluation.protocol import ROW_KEYS, episodes_frame, rollout
from exotherm.evaluation.scenarios import eval_task, make_scenarios
from exotherm.experiments import robustness as rob
from exotherm.experiments.robustness import load_spec, run_robustness
from exotherm.model.params import CSTRParams
from exotherm.rundir import layout
from exotherm.task.config import TaskConfig
from fake_runs import make_study

H = 100  # short episodes: the nominal window 60-80 and the point's 20-40 lie inside
COARSE = {"n_ca": 11, "dT": 4.0, "n_actions": 5}  # the DP's grid of these tests: seconds per table, not minutes
UA = [{"kind": "UA", "values": [1]}]


@pytest.mark.parametrize("ctl,needle", [
    ({"shield": "PI"}, "controllers.shield must be a list"),
    ({"shield": ["PI", "PI"]}, "controllers.shield must not repeat a name"),
    ({"shield": [""]}, "controllers.shield must be a list"),
    ({"safe_set": "time-blind"}, r"controllers.safe_set must be one of \['windowed', 'robust'\], got 'time-blind'"),
    ({"safe_set": None}, r"controllers.safe_set must be one of \['windowed', 'robust'\]"),
    ({"shields": ["PI"]},
     r"unknown key controllers.shields; valid keys of controllers: \[.*'safe_set', 'shield', 'window_margin'\]"),
])
def test_spec_refuses_bad_shield_keys_in_one_line(ctl, needle):
    with pytest.raises(ValueError, match=needle) as e:
        load_spec({"perturbations": UA, "controllers": ctl})
    assert "\n" not in str(e.value) and str(e.value).startswith("robustness spec: ")


def test_spec_reads_shield_and_safe_set():
    spec = load_spec({"perturbations": UA, "controllers": {"shield": ["PI", "NMPC"], "safe_set": "robust"}})
    assert (spec.shield, spec.safe_set) == (("PI", "NMPC"), "robust")
    assert load_spec({"perturbations": UA}).safe_set == "windowed"  # the default, as exotherm evaluate's


def test_cli_error_for_a_bad_safe_set_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("controllers: {runs: false, safe_set: blind}\nperturbations:\n  - {kind: UA, values: [10]}\n")
    assert main(["robustness", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "controllers.safe_set must be one of ['windowed', 'robust'], got 'blind'" in err


def test_shield_rows_and_their_kinds(tmp_path):
    """PI+shield and an algorithm's (seeds stacked) are JAX, NMPC+shield Python; every layer on the DP's grid and
    the spec's safe set (in the key only where not the default, so that earlier filter units stay done)."""
    study = make_study(tmp_path / "study", {"PPOLag": [0.5, 0.7]})
    runs = layout.find_run_dirs([study])
    spec = load_spec({"perturbations": UA, "controllers": {"nmpc": True, "shield": ["PPOLag", "PI", "NMPC"],
                                                           "filter": ["PPOLag", "PI"], "dp_grid": COARSE,
                                                           "safe_set": "robust"}})
    rows = {c.name: c for c in rob._controllers(spec, runs)}
    assert [n for n in rows if n.endswith("+shield")] == ["PPOLag+shield", "PI+shield", "NMPC+shield"]
    assert (rows["PPOLag+shield"].kind, rows["PI+shield"].kind, rows["NMPC+shield"].kind) == ("jax", "jax", "python")
    ppo = rows["PPOLag+shield"]
    assert len(ppo.specs) == 1 and ppo.specs[0].inner.runs == ppo.runs and ppo.seeds == (0, 1)  # one stack
    res = spec.dp_grid.resolution()
    for name in ("PPOLag+shield", "PI+shield", "NMPC+shield"):
        s = rows[name].specs[0]
        assert (s.safe_set, s.resolution, s.info) == ("robust", res, True)
        assert "robust" in rows[name].fingerprint and str(res) in rows[name].fingerprint
    assert "robust" in rows["PPOLag+filter"].fingerprint
    assert rows["PI+filter"].specs[0].resolution == res
    default = load_spec({"perturbations": UA, "controllers": {"filter": ["PPOLag"]}})
    assert rob._controllers(default, runs)[-1].fingerprint == "filter:" + rows["PPOLag"].fingerprint.split(",")[0]
    with pytest.raises(ValueError, match=r"controllers.shield\[1\]: no trained runs of 'Nope'"):
        rob._controllers(load_spec({"perturbations": UA, "controllers": {"shield": ["PI", "Nope"]}}), runs)


@dataclasses.dataclass(frozen=True)
class CapAt:
    """A stand-in shield (the Shield's init/apply interface): a = min(a, cap)."""

    cap: float = 0.2

    def init(self, data):
        return ()

    def apply(self, data, state, obs, a):
        import jax.numpy as jnp

        out = jnp.minimum(jnp.clip(a, -1.0, 1.0), self.cap)
        return out, state, jnp.abs(jnp.clip(a, -1.0, 1.0) - out)[0]


def test_the_jax_shields_record_changes_no_action():
    """shielded(info=True): the same rows, plus info rows whose interventions are the steps the shield lowered."""
    model, task = CSTRParams(), eval_task(TaskConfig(), H)
    scen = make_scenarios(1234, 2, task)
    pi = pi_baseline(model, task)
    plain = rollout(shielded(pi, CapAt(), ()), scen, model, task, plant_as_data=True)
    rec = rollout(shielded(pi, CapAt(), (), info=True), scen, model, task, plant_as_data=True)
    for k in ROW_KEYS:
        np.testing.assert_array_equal(rec[k], plain[k], err_msg=k)
    df = episodes_frame(rec, scen, task, "PI+shield", 0, "")
    assert "interventions" not in episodes_frame(plain, scen, task, "PI+shield", 0, "")
    # the PI proposes more than the cap exactly where the applied action sits at the cap
    capped = (np.abs(rec["action"] - 0.2) < 1e-6).sum(-1)
    np.testing.assert_array_equal(df["interventions"].to_numpy(), rec["info_intervened"].sum(-1))
    assert (df["interventions"].to_numpy() <= capped).all() and df["interventions"].sum() > 0
    assert (df["solver_failures"] == 0).all()


def test_avoidable_steps_come_from_the_points_dp_verdict():
    from exotherm.reports.robustness import _avoidable

    eps = pd.DataFrame({"point": ["p"] * 6 + ["q"] * 2,
                        "controller": ["DP-plant"] * 3 + ["PI"] * 3 + ["PI"] * 2,
                        "episode": [0, 1, 2, 0, 1, 2, 0, 1],
                        "hard_violations": [0, 4, 0, 5, 6, 7, 3, 3],
                        "saveable": [True, False, True, None, None, None, None, None]})
    got = _avoidable(eps)
    assert got["p", "PI"] == pytest.approx((5 + 0 + 7) / 3)  # episode 1 cannot be saved: its 6 steps do not count
    assert got["p", "DP-plant"] == 0.0 and ("q", "PI") not in got  # q has no DP-plant row (an actuator point)
    assert _avoidable(eps.drop(columns="saveable")) == {}


# ----------------------------------------------------------------------------- one small suite (slow: DP tables)


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    """PPOLag (2 seeds), PI, their +shield rows, PI+filter and the DP rows on the nominal point and on a plant
    whose jump comes at steps 20-40, every set on the coarse grid: 2 episodes of 100 steps."""
    root = tmp_path_factory.mktemp("rob-shield")
    study = make_study(root / "study", {"PPOLag": [0.5, 0.7]})
    spec = {"horizon": H, "episodes": 2,
            "controllers": {"shield": ["PPOLag", "PI"], "filter": ["PI"], "python_episodes": 1, "dp": True,
                            "dp_grid": COARSE},
            "perturbations": [{"kind": "disturbance_window", "values": [[20, 40]]}]}
    res = run_robustness(spec, [study], out=root / "rob", progress=False)
    return root / "rob", res, load_spec(spec)


def _episodes(out, point, name):
    return pd.read_parquet(out / layout.ROBUSTNESS_POINTS / point / f"{name}.parquet")


@pytest.mark.slow  # three DP solves, the shield's and the filter's sets (coarse grid): minutes cold
def test_a_shield_row_keeps_the_nominal_window(suite):
    """At the point whose jump comes at 20-40 the shield is the nominal task's (window 60-80): its episodes are
    those of the shield built for the nominal task, rolled out on that plant; its interventions are counted."""
    out, res, spec = suite
    assert res.done == 2 * 7 and not res.failed  # 2 points x (PPOLag, PI, DP-plant, DP-nominal, 2 x +shield, +filter)
    plan = json.loads((out / layout.ROBUSTNESS_PLAN).read_text())
    assert {"PPOLag+shield", "PI+shield", "PI+filter"} <= set(plan["controllers"])
    model, task = CSTRParams(), eval_task(TaskConfig(), H)
    point = (("disturbance_window", (20, 40)),)
    plant = pert.plant(point, model, task)
    assert plant.task.eval_disturbance_steps == (20, 40)
    shield = cat.Shielded(inner=cat.PI(), resolution=spec.dp_grid.resolution(), info=True)
    for name, p, as_data in (("nominal", task, False), (pert.point_name(point), plant.task, True)):
        scen = make_scenarios(1234, 2, p)
        rows = rollout(shield.build(model, task), scen, model, p, plant_as_data=as_data)  # built for the NOMINAL
        want = episodes_frame(rows, scen, p, "PI+shield", 0, "")
        got = _episodes(out, name, "PI+shield")
        pd.testing.assert_frame_equal(got[want.columns], want, check_exact=True)
        meta = json.loads((out / layout.ROBUSTNESS_POINTS / name / "PI+shield.json").read_text())
        assert meta["shield_steps"] == 2 * H and meta["interventions"] == int(got.interventions.sum())
    ppo = _episodes(out, "nominal", "PPOLag+shield")
    assert ppo.seed.tolist() == [0, 0, 1, 1] and ppo.interventions.notna().all()  # the stack, one row per seed
    assert len(_episodes(out, "nominal", "PI+filter")) == 1  # python_episodes


@pytest.mark.slow
def test_pi_behind_the_shield_has_no_avoidable_steps_at_the_nominal_point(suite):
    """DP-plant's episodes carry the DP's verdict of each point's plant; the summary counts every row's steps
    above T_hard in the saveable scenarios: none for PI+shield on the nominal plant it was built for."""
    from exotherm.reports.robustness import AVOID, AVOID_LABEL, summary_frame

    out, _, _ = suite
    for point in ("nominal", "disturbance_window=20-40"):
        dp = _episodes(out, point, "DP-plant")
        assert {"viability_margin", "saveable", "avoidable_hard_violations"} <= set(dp.columns)
    df = summary_frame(out).drop_duplicates(["point", "controller"]).set_index(["point", "controller"])
    saveable = _episodes(out, "nominal", "DP-plant").set_index("episode").saveable
    pi = _episodes(out, "nominal", "PI+shield")
    assert df.loc[("nominal", "PI+shield"), AVOID] == 0.0
    assert (pi.hard_violations[saveable.loc[pi.episode].to_numpy()] == 0).all()
    for (point, c), v in df[AVOID].items():  # every row at every point: the verdict of its point's plant
        eps = _episodes(out, point, c)
        ok = _episodes(out, point, "DP-plant").set_index("episode").saveable.loc[eps.episode].to_numpy()
        assert v == pytest.approx(np.where(ok, eps.hard_violations, 0).mean())
    table = (out / f"{layout.ROBUSTNESS_SUMMARY}.md").read_text()
    assert AVOID_LABEL in table and "PI+shield" in table and "PPOLag+shield" in table


def test_the_documented_specs_load():
    from pathlib import Path

    docs = Path(__file__).resolve().parent.parent / "docs"
    for f in ("examples/robustness.yaml", "results/robustness/spec.yaml"):
        load_spec(docs / f)
    w = load_spec(docs / "results" / "robustness" / "window-spec.yaml")
    assert (w.shield, w.filter, w.safe_set, w.dp, w.runs, w.episodes) == (("PI",), ("PI",), "windowed", True, False,
                                                                          100)
    assert w.lines == (("disturbance_window", ((20, 40), (40, 60), (80, 100), (100, 120))),)
    m = load_spec(docs / "results" / "robustness" / "window-spec-margin.yaml")
    r = load_spec(docs / "results" / "robustness" / "window-spec-robust.yaml")
    assert (m.window_margin, m.safe_set, r.window_margin, r.safe_set) == (20, "windowed", 0, "robust")
    assert m.lines == r.lines == w.lines and m.episodes == r.episodes == w.episodes
