"""exotherm robustness (issue 12): the spec, the perturbed plant, resume, the CLI and the report hook."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from exotherm.cli import main
from exotherm.evaluation import perturbations as pert
from exotherm.evaluation.actuator import Actuator, actuate
from exotherm.evaluation.controllers import pi_baseline, pi_baseline_numpy
from exotherm.evaluation.protocol import rollout
from exotherm.evaluation.scenarios import eval_task, make_scenarios
from exotherm.experiments.evaluate import evaluate_runs
from exotherm.experiments.robustness import load_spec, run_robustness
from exotherm.model.params import CSTRParams
from exotherm.rundir import layout
from exotherm.task.config import TaskConfig
from fake_runs import make_study

H, EPISODES = 100, 4  # short episodes: the disturbance window 60-80 still lies inside
PI_ONLY = {"controllers": {"runs": False, "pi": True}, "horizon": H, "episodes": EPISODES}


@pytest.mark.parametrize("spec,field", [
    ({"perturbations": [{"kind": "UA", "values": [10]}], "episodes": 0}, "episodes"),
    ({"perturbations": []}, "perturbations"),
    ({"perturbations": [{"kind": "UA", "values": [10]}], "bogus": 1}, "bogus"),
    ({"perturbations": [{"kind": "UA", "values": [10]}, {"kind": "UAA", "values": [1]}]}, r"perturbations\[1\]\.kind"),
    ({"perturbations": [{"kind": "UA", "values": [10]}, {"kind": "k0", "values": [5]},
                        {"kind": "noise_scale", "values": [1, -2]}]},
     r"perturbations\[2\]\.values\[1\] must be >= 0, got -2"),
    ({"perturbations": [{"kind": "UA", "values": [-100]}]}, r"perturbations\[0\]\.values\[0\] must be > -100"),
    ({"perturbations": [{"kind": "disturbance_window", "values": [[80, 60]]}]}, r"perturbations\[0\]\.values\[0\]"),
    ({"perturbations": [{"kind": "disturbance_window", "values": [[60, 300]]}]}, r"values\[0\].*horizon \(300\)"),
    ({"perturbations": [{"kind": "actuator_bias", "values": [1.5]}]}, r"values\[0\] must lie in \[-1, 1\]"),
    ({"perturbations": [{"kind": "UA", "values": []}]}, r"perturbations\[0\]\.values"),
    ({"perturbations": [{"kind": "UA", "values": [10, 10]}]}, "must not repeat a value"),
    ({"perturbations": [{"grid": [{"kind": "UA", "values": [1]}]}]}, r"perturbations\[0\]\.grid"),
    ({"perturbations": [{"grid": [{"kind": "UA", "values": [1]}, {"kind": "UA", "values": [2]}]}]},
     r"perturbations\[0\]\.grid\[1\]\.kind"),
    ({"perturbations": [{"kind": "UA", "values": [1]}], "controllers": {"nmpc": "yes"}}, "controllers.nmpc"),
    ({"perturbations": [{"kind": "UA", "values": [1]}], "controllers": {"filter": "PPO"}}, "controllers.filter"),
    ({"perturbations": [{"kind": "UA", "values": [1]}], "controllers": {"filter_seeds": 0}},
     "controllers.filter_seeds"),
    ({"perturbations": [{"kind": "UA", "values": [1]}], "controllers": {"python_episodes": 0}},
     "controllers.python_episodes"),
    ({"perturbations": [{"kind": "UA", "values": [1]}], "controllers": {"dp": 1}}, "controllers.dp"),
    ({"perturbations": [{"kind": "UA", "values": [1]}], "controllers": {"dp_grid": {"nca": 3}}},
     "controllers.dp_grid"),
    ({"perturbations": [{"kind": "UA", "values": [1]}], "controllers": {"dp_grid": {"dT": -1}}},
     r"controllers.dp_grid.dT must be a finite number > 0"),
])
def test_spec_errors_name_the_field(spec, field):
    with pytest.raises(ValueError, match=field):
        load_spec(spec)


def test_spec_points_include_each_lines_nominal_value():
    spec = load_spec({"perturbations": [{"kind": "UA", "values": [-30, 30]},
                                        {"kind": "disturbance_magnitude", "values": [0, 40]},
                                        {"grid": [{"kind": "k0", "values": [-10, 10]},
                                                  {"kind": "noise_scale", "values": [0, 2]}]}]})
    task = eval_task(TaskConfig())
    pts = spec.points(task)
    assert pts[0] == ()
    assert (("UA", 0.0),) in pts and (("disturbance_magnitude", 20.0),) in pts
    assert sum(len(p) == 2 for p in pts) == 4
    model = CSTRParams()
    assert pert.is_nominal(pert.plant((("UA", 0.0),), model, task), model, task)
    p = pert.plant((("UA", -30), ("actuator_lag", 0.5)), model, task)
    assert p.model.UA == pytest.approx(3.5e4) and p.actuator == Actuator(0.0, 0.5)


def test_python_episodes_and_only(tmp_path):
    spec = load_spec({"perturbations": [{"kind": "UA", "values": [5]}], "episodes": 30,
                      "controllers": {"python_episodes": 10}})
    assert (spec.episodes_of("python"), spec.episodes_of("policy"), spec.episodes_of("jax")) == (10, 30, 30)
    study = make_study(tmp_path / "study", {"PPOLag": [0.5]})
    small = {"horizon": H, "episodes": 2, "perturbations": [{"kind": "UA", "values": [-10]}]}
    res = run_robustness(small, [study], out=tmp_path / "o", only=["PI"], progress=False)
    assert res.done == 2 and not list((tmp_path / "o").rglob("PPOLag.json"))
    plan = json.loads((tmp_path / "o" / layout.ROBUSTNESS_PLAN).read_text())
    assert plan["controllers"] == ["PPOLag", "PI"]  # the spec's, whatever a process evaluates
    with pytest.raises(ValueError, match="only: no controller 'NMPC'"):
        run_robustness(small, [study], out=tmp_path / "o", only=["NMPC"], progress=False)


def test_two_configs_of_one_algorithm_are_two_controllers(tmp_path):
    make_study(tmp_path / "runs" / "cfgA", {"PPOLag": [0.5]})
    make_study(tmp_path / "runs" / "cfgB", {"PPOLag": [0.7]})
    small = {"horizon": H, "episodes": 2, "perturbations": [{"kind": "UA", "values": [-10]}]}
    run_robustness(small, [tmp_path / "runs"], only=["PI"], progress=False)
    plan = json.loads((tmp_path / "runs" / layout.ROBUSTNESS_DIR / layout.ROBUSTNESS_PLAN).read_text())
    assert plan["controllers"] == ["PPOLag@cfgA", "PPOLag@cfgB", "PI"]


def test_zero_actuator_is_exactly_the_ideal_one():
    """bias 0 and tau 0 inside the perturbed programs (JAX as data, Python loop) change no number."""
    model, task = CSTRParams(), eval_task(TaskConfig(), H)
    scen = make_scenarios(1234, 3, task)
    for ctrl, kw in ((pi_baseline(model, task), {"plant_as_data": True}), (pi_baseline_numpy(model, task), {})):
        ref = rollout(ctrl, scen, model, task, **kw)
        got = rollout(ctrl, scen, model, task, actuator=Actuator(0.0, 0.0), **kw)
        for k in ref:
            np.testing.assert_array_equal(got[k], ref[k], err_msg=k)
    assert actuate(0.5, -1.0, False, 0.0, Actuator(tau=0.1).alpha(0.05)) < 0.5  # the lag lags
    assert actuate(0.9, 0.0, True, 0.3, 0.9) == 1.0  # biased and clipped, no lag at the first step


def test_plant_as_data_matches_constants_to_rounding():
    model, task = CSTRParams(), eval_task(TaskConfig(), H)
    scen = make_scenarios(1234, 3, task)
    ctrl = pi_baseline(model, task)
    a = rollout(ctrl, scen, model, task)
    b = rollout(ctrl, scen, model, task, plant_as_data=True)
    np.testing.assert_allclose(b["T"], a["T"], rtol=0, atol=0.05)  # float32 rounding (docs/model.md)


@pytest.mark.slow  # 3-13 s from a cold JAX cache: keeps `make test` within 4 min
def test_zero_perturbation_is_the_protocol_and_mismatch_changes_the_plant(tmp_path):
    """Every zero-valued point IS the nominal point, whose numbers are exotherm evaluate's; UA -30 %
    (less cooling) raises the PI's peak T; resume skips finished units and redoes an interrupted one."""
    study = make_study(tmp_path / "study", {"PPOLag": [0.5, 0.7]})
    spec = {"horizon": H, "episodes": EPISODES, "perturbations": [
        {"kind": "UA", "values": [-30, 0]}, {"kind": "noise_scale", "values": [1]},
        {"kind": "actuator_bias", "values": [0]}, {"kind": "init_T_widen", "values": [0]}]}
    res = run_robustness(spec, [study], progress=False)
    out = study / layout.ROBUSTNESS_DIR
    plan = json.loads((out / layout.ROBUSTNESS_PLAN).read_text())
    names = {p["name"] for p in plan["points"]}
    assert names == {"nominal", "UA=-30"}  # UA 0, noise x1, bias 0, widen 0: the nominal point
    assert res.done == 2 * 2 and res.skipped == 0  # 2 points x (PPOLag, PI)

    ev = evaluate_runs([study], episodes=EPISODES, horizon=H, out=tmp_path / "ev", progress=False).episodes
    nominal = pd.concat([pd.read_parquet(out / layout.ROBUSTNESS_POINTS / "nominal" / f"{c}.parquet")
                         for c in ("PPOLag", "PI")], ignore_index=True)
    cols = ["algo", "seed", "episode", "T0", "return", "cost", "violations", "max_T", "rmse_T", "mean_abs_dTc"]
    pd.testing.assert_frame_equal(nominal[cols].sort_values(["algo", "seed", "episode"]).reset_index(drop=True),
                                  ev[cols].sort_values(["algo", "seed", "episode"]).reset_index(drop=True),
                                  check_exact=True)

    pi_nom = pd.read_parquet(out / layout.ROBUSTNESS_POINTS / "nominal" / "PI.parquet")
    pi_ua = pd.read_parquet(out / layout.ROBUSTNESS_POINTS / "UA=-30" / "PI.parquet")
    assert (pi_ua.max_T.to_numpy() > pi_nom.max_T.to_numpy()).all()
    np.testing.assert_array_equal(pi_ua.T0, pi_nom.T0)  # the same scenarios (common random numbers)

    again = run_robustness(spec, [study], progress=False)
    assert (again.done, again.skipped) == (0, 4)
    (out / layout.ROBUSTNESS_POINTS / "UA=-30" / "PI.json").unlink()  # interrupted before its meta was written
    third = run_robustness(spec, [study], progress=False)
    assert (third.done, third.skipped) == (1, 3)
    table = (out / f"{layout.ROBUSTNESS_SUMMARY}.md").read_text()
    assert "UA" in table and "PPOLag" in table
    assert (out / "figures" / "robustness_UA.png").exists()


@pytest.mark.slow
def test_pi_only_grid_writes_a_heat_map(tmp_path):
    spec = {**PI_ONLY, "episodes": 2, "perturbations": [{"kind": "UA", "values": [-20]},
        {"grid": [{"kind": "UA", "values": [-20, 0]}, {"kind": "disturbance_magnitude", "values": [20, 40]}]}]}
    res = run_robustness(spec, out=tmp_path / "rob", progress=False)
    assert res.done == 4  # nominal, UA -20 (also the cell -20/20), the cells -20/40 and 0/40
    plan = json.loads((tmp_path / "rob" / layout.ROBUSTNESS_PLAN).read_text())
    assert [p["name"] for p in plan["points"]].count("UA=-20") == 2
    assert (tmp_path / "rob" / "figures" / "robustness_UA_x_disturbance_magnitude.png").exists()


def test_report_embeds_a_robustness_folder(tmp_path):
    from exotherm.reports.report import build_report

    study = make_study(tmp_path / "study", {"PPOLag": [0.5]})
    run_robustness({**PI_ONLY, "episodes": 2, "perturbations": [{"kind": "T_f", "values": [-3]}]},
                   out=study / layout.ROBUSTNESS_DIR, progress=False)
    res = build_report(study, tmp_path / "report", reps=50, progress=False)
    page = res.html.read_text()
    assert "Robustness: every controller on perturbed plants" in page and "robustness_T_f" in page
    assert (tmp_path / "report" / f"{layout.ROBUSTNESS_SUMMARY}.csv").exists()


def test_cli_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("perturbations:\n  - {kind: UA, values: [10]}\n  - {kind: k0, values: [5]}\n"
                   "  - {kind: noise_scale, values: [-1]}\n")
    assert main(["robustness", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "perturbations[2].values[0] must be >= 0" in err
    assert main(["robustness", str(tmp_path / "missing.yaml")]) == 2
    assert "cannot read robustness spec" in capsys.readouterr().err
    good = tmp_path / "good.yaml"
    good.write_text("perturbations:\n  - {kind: UA, values: [10]}\n")
    assert main(["robustness", str(good)]) == 2  # runs are asked for but none given
    assert "--runs" in capsys.readouterr().err
    assert main(["robustness", str(good), "--runs", str(tmp_path / "nope")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["robustness", str(good), "--runs", str(tmp_path), "--episodes", "0"]) == 2
    assert "--episodes" in capsys.readouterr().err
    assert main(["robustness", str(good), "--runs", str(tmp_path), "--only", ","]) == 2
    assert "--only" in capsys.readouterr().err


# ----------------------------------------------------------------------------- --ray (the sweep's runner)


@pytest.fixture(scope="module")
def ray_local(tmp_path_factory):
    import ray

    from exotherm.experiments.sweep.ray_driver import SCRATCH_ENV

    scratch = tmp_path_factory.mktemp("ray-scratch")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {SCRATCH_ENV: str(scratch)}})
    yield scratch
    ray.shutdown()


def _tiny(tmp_path):
    study = make_study(tmp_path / "study", {"PPOLag": [0.5]})
    spec = {"horizon": H, "episodes": 2, "perturbations": [{"kind": "UA", "values": [-30]}]}
    return study, spec


@pytest.mark.slow  # a Ray instance and its workers' JAX compilation: ~1 min
def test_ray_writes_the_local_runs_files_and_resumes(ray_local, tmp_path, capsys):
    study, spec = _tiny(tmp_path)
    local = run_robustness(spec, [study], out=tmp_path / "local", progress=False)
    on_ray = run_robustness(spec, [study], out=tmp_path / "ray", progress=True, ray=True)
    assert (local.done, on_ray.done, on_ray.skipped, on_ray.failed) == (4, 4, 0, {})  # 2 points x (PPOLag, PI)
    shown = "".join(capsys.readouterr())  # the bar (stderr) and the status lines (stdout)
    assert "robustness: 4 job(s) to run on Ray" in shown and "finished UA=-30 PI" in shown
    pts = tmp_path / "local" / layout.ROBUSTNESS_POINTS
    files = sorted(p.relative_to(pts).as_posix() for p in pts.rglob("*.parquet"))
    assert files == ["UA=-30/PI.parquet", "UA=-30/PPOLag.parquet", "nominal/PI.parquet", "nominal/PPOLag.parquet"]
    for f in files:  # byte-identical episodes
        assert (tmp_path / "ray" / layout.ROBUSTNESS_POINTS / f).read_bytes() == (pts / f).read_bytes(), f
        assert (tmp_path / "ray" / layout.ROBUSTNESS_POINTS / f).with_suffix(".json").exists()
    for name in (f"{layout.ROBUSTNESS_SUMMARY}.md", "figures/robustness_UA.png"):  # the driver's summary
        assert (tmp_path / "ray" / name).exists(), name
    again = run_robustness(spec, [study], out=tmp_path / "ray", progress=False, ray=True)
    assert (again.done, again.skipped) == (0, 4)
    (tmp_path / "ray" / layout.ROBUSTNESS_POINTS / "nominal" / "PI.json").unlink()  # interrupted
    third = run_robustness(spec, [study], out=tmp_path / "ray", progress=False, ray=True, storage="gather")
    assert (third.done, third.skipped) == (1, 3)  # redone in the worker's scratch folder, written by the driver
    assert (tmp_path / "ray" / layout.ROBUSTNESS_POINTS / "nominal" / "PI.parquet").read_bytes() == (
        pts / "nominal" / "PI.parquet").read_bytes()


@pytest.mark.slow
def test_a_failed_ray_job_is_reported_and_the_others_finish(ray_local, tmp_path, monkeypatch, capsys):
    from exotherm.evaluation import catalogue as cat
    from exotherm.experiments import robustness as rob

    study, spec = _tiny(tmp_path)
    plan = rob._controllers

    def with_a_broken_one(*a, **kw):  # a controller whose run folder no worker can read
        broken = cat.Run("Broken", ("/nonexistent",), "PPOLag")
        return [*plan(*a, **kw), rob.SuiteRow("Broken", "policy", (broken,), "x", algo="PPOLag",
                                              runs=("/nonexistent",))]

    monkeypatch.setattr(rob, "_controllers", with_a_broken_one)
    res = run_robustness(spec, [study], out=tmp_path / "o", progress=False, ray=True)
    assert res.done == 4 and set(res.failed) == {"nominal/Broken", "UA=-30/Broken"}
    assert "/nonexistent is not a folder" in res.failed["nominal/Broken"]
    assert "FAILED nominal/Broken" in res.summary() and not res.files  # no summary of a partial suite
    assert not (tmp_path / "o" / f"{layout.ROBUSTNESS_SUMMARY}.md").exists()


def test_ray_options_need_ray(tmp_path, capsys):
    with pytest.raises(ValueError, match="give ray=True as well"):
        run_robustness({**PI_ONLY, "perturbations": [{"kind": "UA", "values": [-30]}]}, out=tmp_path / "o",
                       progress=False, num_cpus=2)
    good = tmp_path / "good.yaml"
    good.write_text("controllers: {runs: false}\nperturbations:\n  - {kind: UA, values: [10]}\n")
    for args, needle in ((["--num-cpus", "2"], "give --ray as well"), (["--ray", "--num-cpus", "0"], "--num-cpus"),
                         (["--ray", "--num-cpus", "2", "--address", "auto"], "--address")):
        assert main(["robustness", str(good), "--out", str(tmp_path / "o"), *args]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and needle in err, err


def test_gap_to_the_plants_dp_is_on_common_episodes():
    from exotherm.reports.robustness import _plant_dp_gaps

    eps = pd.DataFrame({"point": ["p"] * 5 + ["q"] * 2, "controller": ["DP-plant"] * 2 + ["PI"] * 3 + ["PI"] * 2,
                        "episode": [0, 1, 0, 1, 2, 0, 1], "return": [-100.0, -300.0, -150.0, -300.0, -9e9, -1.0, -2.0]})
    gaps = _plant_dp_gaps(eps)
    assert gaps["p", "PI"] == pytest.approx(100 * (-200.0 + 225.0) / 200.0)  # episode 2 has no DP twin
    assert gaps["p", "DP-plant"] == 0.0 and ("q", "PI") not in gaps  # q has no DP row


@pytest.mark.slow  # three DP solves and their compiled lookaheads: ~20 CPU-s
def test_the_dp_of_each_plant_is_the_gap_reference(tmp_path):
    """controllers.dp: DP-plant solved per point (none at an actuator point), DP-nominal built once; the
    summary's gap column is 100 (R_DP-plant - R) / |R_DP-plant| over the same episodes."""
    from exotherm.reports.robustness import GAP, summary_frame

    spec = {**PI_ONLY, "episodes": 2, "controllers": {"runs": False, "pi": True, "dp": True,
                                                      "dp_grid": {"n_ca": 11, "dT": 4.0, "n_actions": 5}},
            "perturbations": [{"kind": "UA", "values": [-20]}, {"kind": "actuator_lag", "values": [0.2]}]}
    res = run_robustness(spec, out=tmp_path / "rob", progress=False)
    assert res.done == 3 * 3 - 1  # nominal, UA, lag x PI, DP-plant, DP-nominal; no DP-plant at the lag point
    points = tmp_path / "rob" / layout.ROBUSTNESS_POINTS
    assert not (points / "actuator_lag=0.2" / "DP-plant.json").exists()
    eps = {(p.parent.name, p.stem): pd.read_parquet(p) for p in points.glob("*/*.parquet")}
    nominal = [k for k in eps if k[1] == "DP-plant" and k[0] not in ("UA=-20",)][0][0]
    # at the nominal point the plant's DP is the nominal one: the same solve, the same episodes
    np.testing.assert_array_equal(eps[nominal, "DP-plant"]["return"], eps[nominal, "DP-nominal"]["return"])
    df = summary_frame(tmp_path / "rob").drop_duplicates(["point", "controller"]).set_index(["point", "controller"])
    for point in (nominal, "UA=-20"):
        r_dp = eps[point, "DP-plant"]["return"].mean()
        for c in ("PI", "DP-plant", "DP-nominal"):
            want = 100 * (r_dp - eps[point, c]["return"].mean()) / abs(r_dp)
            assert df.loc[(point, c), GAP] == pytest.approx(want)
    assert df.loc[(nominal, "DP-plant"), GAP] == 0.0
    assert np.isnan(df.loc[("actuator_lag=0.2", "PI"), GAP])
    # the UA point's DP was solved for the perturbed reactor: its episodes differ from the nominal DP's there
    assert not np.array_equal(eps["UA=-20", "DP-plant"]["return"], eps["UA=-20", "DP-nominal"]["return"])


def test_figure_lines_tell_every_row_apart():
    """One colour per inner controller (no two controllers share one, hashed variants included), and the
    wrapper in the line style: PI, PI+shield and PI+filter share PI's colour, solid, dashed, dotted."""
    from exotherm.reports.figures import color, distinct_colors
    from exotherm.reports.robustness import _style
    from exotherm.reports.study import unfiltered as _inner

    names = ["APG", "DAgger", "PPO", "PI", "NMPC", "DP-plant", "DP-nominal", "APG+shield", "PI+filter"]
    inner = list(dict.fromkeys(_inner(n) for n in names))
    assert inner == ["APG", "DAgger", "PPO", "PI", "NMPC", "DP-plant", "DP-nominal"]
    colors = distinct_colors(inner)
    assert len(set(colors.values())) == len(inner)
    assert colors["PPO"] == color("PPO")  # an algorithm keeps its own colour where it is free
    assert [_style(n) for n in ("PI", "PI+shield", "PI+filter")] == ["-", "--", ":"]
    clash = distinct_colors(["x", "x-variant"] + [f"v{i}" for i in range(12)])
    assert len(set(clash.values())) == 14
