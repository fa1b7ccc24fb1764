"""Issue 13's fault matrix: every case of the list, one line each (case, expected, observed).

    .venv/bin/python benchmarks/fault_matrix.py            # all cases (trains three tiny jobs, ~1 min)
    .venv/bin/python benchmarks/fault_matrix.py -k resume  # the cases whose name contains "resume"

Each line is ``OK|FAIL  case  | expected: ...  | observed: ...``; the exit status is the
number of failing cases.  The tests that pin each case are tests/test_env_edges.py and
tests/test_run_faults.py.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shutil
import stat
import sys
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

import exotherm  # noqa: F401  (registers the environment)

ENV_ID = "exotherm/UnstableCSTR-v0"
READ_ONLY = Path("/sys/exotherm-read-only-probe")
SMALL = {"algo_cfgs.steps_per_epoch": 300, "logger_cfgs.save_model_freq": 2}
CASES: list[tuple[str, str, Callable[[], tuple[bool, str]]]] = []


def case(name: str, expected: str):
    def deco(fn):
        CASES.append((name, expected, fn))
        return fn

    return deco


def _error_of(fn: Callable[[], object]) -> str:
    try:
        fn()
    except Exception as exc:  # noqa: BLE001 (the observation is the exception)
        return f"{type(exc).__name__}: {exc}"
    return "no error"


def _cli(argv: list[str]) -> tuple[int, str]:
    from exotherm.cli import main

    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            rc = main(argv)
        except SystemExit as exc:  # argparse's usage errors
            rc = exc.code if isinstance(exc.code, int) else 1
    return rc, err.getvalue().strip()


def _one_line(rc: int, err: str, *needles: str) -> tuple[bool, str]:
    ok = rc != 0 and len(err.splitlines()) == 1 and "Traceback" not in err and all(n in err for n in needles)
    return ok, f"exit {rc}, {len(err.splitlines())} line(s): {err[:150]}"


_TMP = Path(tempfile.mkdtemp(prefix="exotherm-faults-"))
_JOBS: dict[str, Path] = {}


def _train(out: Path, **kw):
    from exotherm.experiments.train import train

    return train("PPOLag", seeds=[0, 1], out=out, total_steps=1500, overrides=SMALL, progress=False, **kw)


def _killed_copy(name: str) -> Path:
    if "killed" not in _JOBS:
        _JOBS["ref"] = _train(_TMP / "ref")[0].parent.parent
        _train(_TMP / "killed", stop_after_epochs=4, csv_every_s=0.0)
        _JOBS["killed"] = _TMP / "killed"
    dst = _TMP / name
    shutil.copytree(_JOBS["killed"], dst)
    return dst


def _same_final(a: Path, b: Path) -> bool:
    from exotherm.experiments import checkpoint as ckpt

    za, zb = (dict(np.load(ckpt.latest(r)[1])) for r in (a, b))
    return za.keys() == zb.keys() and all(np.array_equal(za[k], zb[k]) for k in za)


# ----------------------------------------------------------------------------- the numbered list


@case("1 SB3 make_vec_env(n_envs=4) + 64 PPO steps", "trains; render() gives an RGB image")
def _sb3():
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(ENV_ID, n_envs=4, seed=0, env_kwargs={"horizon": 20})
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=64)
    img = venv.get_images()[0]
    return model.num_timesteps >= 64 and img.shape[2] == 3, f"{model.num_timesteps} steps, image {img.shape}"


@case("2 gym.make(mode='eval', horizon=500)", "500-step episodes")
def _horizon():
    import gymnasium as gym

    env = gym.make(ENV_ID, mode="eval", horizon=500)
    env.reset(seed=0)
    n, trunc = 0, False
    while not trunc and n < 1000:
        *_, trunc, _ = env.step(np.array([0.0]))
        n += 1
    return n == 500, f"{n}-step episode (spec max_episode_steps={env.spec.max_episode_steps})"


@case("3 truncated newest checkpoint, rerun train", "one line; resumes from the older intact one")
def _trunc_ckpt():
    out = _killed_copy("trunc")
    bad = out / "PPOLag" / "seed-0" / "checkpoints" / "epoch-000004.npz"
    os.truncate(bad, 30000)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        runs = _train(out)
    lines = err.getvalue().strip().splitlines()
    same = all(_same_final(r, _JOBS["ref"] / "PPOLag" / r.name) for r in runs)
    return len(lines) == 1 and "epoch-000002" in lines[0] and same, \
        f"{len(lines)} line: {lines[0][-90:] if lines else ''}; final params = uninterrupted: {same}"


@case("3 truncated policy.npz: load_policy / evaluate", "one line naming the file, nothing written")
def _trunc_policy():
    out = _killed_copy("trunc-policy")
    pol = out / "PPOLag" / "seed-0" / "policy.npz"
    os.truncate(pol, pol.stat().st_size // 3)
    e1 = _error_of(lambda: exotherm.load_policy(pol.parent))
    rc, err = _cli(["evaluate", str(out), "--episodes", "2"])
    ok, obs = _one_line(rc, err, str(pol))
    written = list(out.rglob("eval"))
    return ok and "damaged" in e1 and not written, f"load_policy: {e1[:70]}...; evaluate: {obs[:80]}; " \
        f"eval folders: {len(written)}"


@case("4 deleted progress.csv of a killed run, rerun train", "refused in one line, nothing written")
def _lost_history():
    out = _killed_copy("history")
    (out / "PPOLag" / "seed-0" / "progress.csv").unlink()
    e = _error_of(lambda: _train(out))
    done = (out / "PPOLag" / "seed-0" / "done.json").exists()
    return "progress.csv is missing" in e and not done, f"{e[:120]}; done.json: {done}"


@case("5 kill between two seeds' checkpoint writes, rerun", "bit-identical to an uninterrupted run")
def _split():
    out = _killed_copy("split")
    (out / "PPOLag" / "seed-1" / "checkpoints" / "epoch-000004.npz").unlink()
    with contextlib.redirect_stdout(io.StringIO()):
        runs = _train(out)
    same = [_same_final(r, _JOBS["ref"] / "PPOLag" / r.name) for r in runs]
    return all(same), f"final checkpoints bitwise equal per seed: {same}"


@case("6 train --out FILE", "one line, exit != 0")
def _train_file():
    f = _TMP / "a-file"
    f.write_text("x")
    return _one_line(*_cli(["train", "--algo", "PPO", "--seeds", "0", "--total-steps", "1e4", "--out", str(f),
                            "--no-progress"]), "is a file")


@case("6 simulate --out FILE", "one line, exit != 0")
def _sim_file():
    f = _TMP / "a-file"
    f.write_text("x")
    return _one_line(*_cli(["simulate", "--out", str(f)]), "is a file")


@case("6 read-only --out: train, simulate, reproduce, evaluate, report", "one line each, exit != 0")
def _read_only():
    from fake_runs import make_study

    study = make_study(_TMP / "study-ro")
    cmds = {
        "train": ["train", "--algo", "PPO", "--seeds", "0", "--out", str(READ_ONLY), "--no-progress"],
        "simulate": ["simulate", "--out", str(READ_ONLY)],
        "reproduce": ["reproduce", "--preset", "quick", "--algos", "PPO", "--seeds", "0", "--out", str(READ_ONLY),
                      "--no-progress"],
        "evaluate": ["evaluate", str(study), "--episodes", "2", "--out", str(READ_ONLY)],
        "report": ["report", str(study), "-o", str(READ_ONLY)],
    }
    res = {k: _one_line(*_cli(v), "not writable")[0] for k, v in cmds.items()}
    return all(res.values()), ", ".join(f"{k} {'ok' if v else 'FAIL'}" for k, v in res.items())


@case("6 evaluate RUNS --out FILE", "one line; no seed's eval folder written")
def _eval_file():
    from fake_runs import make_study

    study = make_study(_TMP / "study-file")
    f = _TMP / "a-file"
    f.write_text("x")
    ok, obs = _one_line(*_cli(["evaluate", str(study), "--episodes", "2", "--out", str(f)]), "is a file")
    written = list(study.rglob("eval"))
    return ok and not written, f"{obs}; eval folders written: {len(written)}"


@case("7 CSTRVectorEnv(2) initial_state [[0.5,-350],[-0.5,350]]", "ValueError naming initial_state")
def _vec_x0():
    from exotherm.envs.vector_env import CSTRVectorEnv

    e = _error_of(lambda: CSTRVectorEnv(2).reset(options={"initial_state": [[0.5, -350], [-0.5, 350]]}))
    return e.startswith("ValueError: initial_state"), e[:120]


@case("8 NaN/inf action: NumPy vector, Gymnasium", "ValueError")
def _nan_np():
    import gymnasium as gym

    from exotherm.envs.vector_env import CSTRVectorEnv

    env = gym.make(ENV_ID)
    env.reset(seed=0)
    venv = CSTRVectorEnv(2)
    venv.reset(seed=0)
    errs = [_error_of(lambda b=b: env.step(np.array([b]))) for b in (np.nan, np.inf)]
    errs += [_error_of(lambda b=b: venv.step(np.array([[0.0], [b]]))) for b in (np.nan, -np.inf)]
    return all(e.startswith("ValueError: action must be finite") for e in errs), f"{len(errs)} x {errs[0][:40]}"


@case("8 NaN/inf action: JAX env (jit)", "episode ends, every number finite")
def _nan_jax():
    import jax
    import jax.numpy as jnp

    from exotherm.envs.jax_env import CSTRJaxEnv, EnvParams

    env, params = CSTRJaxEnv(), EnvParams()
    step = jax.jit(env.step, static_argnums=3)
    _, s = env.reset(jax.random.PRNGKey(0), params)
    out = []
    for b in (np.nan, np.inf, -np.inf):
        o, s2, r, c, term, trunc, info = step(jax.random.PRNGKey(1), s, jnp.array([b]), params)
        leaves = jax.tree_util.tree_leaves((o, s2, r, c, info))
        out.append(bool(term) and all(np.all(np.isfinite(np.asarray(x, np.float64))) for x in leaves))
    return all(out), f"terminated with finite outputs: {out}"


# ----------------------------------------------------------------------------- rough edges


@case("Ctrl-C during train", "one line, exit 130")
def _ctrl_c():
    import exotherm.experiments.train as tr

    orig = tr.train

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    tr.train = interrupted
    try:
        rc, err = _cli(["train", "--algo", "PPO", "--seeds", "0", "--no-progress"])
    finally:
        tr.train = orig
    return rc == 130 and len(err.splitlines()) == 1 and "resume" in err, f"exit {rc}: {err}"


@case("actions '0.5', True, [[0.1]], 0.5 to the Gymnasium env", "ValueError (as Box rejects them)")
def _actions():
    import gymnasium as gym

    env = gym.make(ENV_ID)
    env.reset(seed=0)
    errs = [_error_of(lambda a=a: env.step(a)) for a in ("0.5", True, [[0.1]], 0.5)]
    return all(e.startswith("ValueError") for e in errs), "; ".join(e[:45] for e in errs)


@case("np.float32 / np.int64 config values", "accepted (as Python numbers)")
def _np_scalars():
    from exotherm.envs.cstr_env import UnstableCSTREnv

    env = UnstableCSTREnv(dt=np.float32(0.05), horizon=np.int64(50))
    return type(env.task.dt) is float and type(env.task.horizon) is int, \
        f"dt {type(env.task.dt).__name__}, horizon {type(env.task.horizon).__name__}"


@case("reset options (0.5,), None, disturbance_step 10**12, T0=5000", "ValueError naming the option each")
def _reset_opts():
    from exotherm.envs.cstr_env import UnstableCSTREnv

    env = UnstableCSTREnv()
    bad = [{"initial_state": (0.5,)}, {"initial_state": None}, {"disturbance_step": 10**12},
           {"initial_state": (0.5, 5000.0)}]
    errs = [_error_of(lambda o=o: env.reset(options=o)) for o in bad]
    ok = all(e.startswith("ValueError") and next(iter(o)) in e for e, o in zip(errs, bad, strict=True))
    return ok, "; ".join(e[12:50] for e in errs)


@case("integrator='paper', 2000 reactors x 300 random steps", "no state with C_A < 0 or T < 240 K")
def _paper():
    from exotherm.envs.vector_env import CSTRVectorEnv

    env = CSTRVectorEnv(2000, integrator="paper", mode="eval")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    lo_ca, lo_T, div = np.inf, np.inf, 0
    for _ in range(300):
        *_, info = env.step(rng.uniform(-1, 1, (2000, 1)))
        lo_ca, lo_T = min(lo_ca, info["state"][:, 0].min()), min(lo_T, info["state"][:, 1].min())
        div += int(info["diverged"].sum())
    return lo_ca >= -1e-3 and lo_T >= 239.9, f"min C_A {lo_ca:.4f}, min T {lo_T:.1f} K, {div} divergences flagged"


@case("gym.make_vec(vectorization_mode='vector_entry_point')", "the NumPy vector env")
def _make_vec():
    import gymnasium as gym

    venv = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point")
    return type(venv.unwrapped).__name__ == "CSTRVectorEnv", type(venv.unwrapped).__name__


@case("train --set cost_limit=40", "accepted as the constrained algorithm's cost limit")
def _alias():
    from exotherm.experiments.train import resolve_config

    cfg = resolve_config("PPOLag", [0], None, ["cost_limit=40"])
    return cfg.cost_limit == 40, f"PPOLag cost_limit {cfg.cost_limit}"


@case("evaluate/report on an unfinished run", "tables say unfinished")
def _unfinished():
    from exotherm.reports import tables
    from exotherm.reports.study import load_study
    from fake_runs import make_study

    study = make_study(_TMP / "study-unfinished")
    run = study / "PPO" / "seed-1"
    (run / "meta.json").write_text(json.dumps({"algo": "PPO", "seed": 1}))
    rc, _ = _cli(["evaluate", str(study), "--episodes", "2"])
    s = load_study(study)
    t4, t5 = tables.table4(s).to_markdown(), tables.table5(s).to_markdown()
    return rc == 0 and "unfinished" in t4 and "unfinished" in t5, \
        f"Table 4: {'flagged' if 'unfinished' in t4 else 'not flagged'}, Table 5: " \
        f"{'flagged' if 'unfinished' in t5 else 'not flagged'}"


@case("file modes of training and evaluation files", "one umask-respecting mode")
def _modes():
    from exotherm.rundir.atomic import file_mode

    if "ref" not in _JOBS:
        _killed_copy("modes")
    run = _JOBS["ref"] / "PPOLag" / "seed-0"
    _cli(["evaluate", str(run), "--episodes", "2", "--out", str(_TMP / "pi")])
    modes = sorted({oct(stat.S_IMODE(p.stat().st_mode)) for p in run.rglob("*") if p.is_file()})
    return modes == [oct(file_mode())], f"modes {modes}, umask gives {oct(file_mode())}"


@case("Figure 2: C_A band and limit colours", "band >= 0; no limit in an algorithm's colour")
def _figure2():
    import matplotlib.colors as mcolors

    from exotherm.experiments.evaluate import evaluate_runs
    from exotherm.reports import figures
    from exotherm.reports.study import load_study
    from fake_runs import make_study

    root = make_study(_TMP / "study-fig")
    evaluate_runs([root], episodes=6, eval_seed=2, progress=False)
    study = load_study(root)
    fig = figures.figure2(study)
    low = min(np.min(c.get_paths()[0].vertices[:, 1]) for c in fig.axes[0].collections if c.get_paths())
    algo = {mcolors.to_hex(figures.color(a)) for a in study.eval_algos}
    lim = [ln.get_color() for ln in fig.axes[1].lines if ln.get_label() == "$T_{hard}$"]
    clash = [c for c in lim if mcolors.to_hex(c) in algo]
    return low >= 0 and not clash, f"lowest C_A band {low:.3f}, T_hard colour {lim}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-k", default="", help="run only the cases whose name contains this text")
    args = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))  # fake_runs
    warnings.filterwarnings("ignore")
    failed = 0
    for name, expected, fn in CASES:
        if args.k.lower() not in name.lower():
            continue
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                ok, observed = fn()
        except Exception as exc:  # noqa: BLE001 (a case that crashes is a failing case)
            ok, observed = False, f"crashed: {type(exc).__name__}: {' '.join(str(exc).split())[:150]}"
        failed += not ok
        print(f"{'OK  ' if ok else 'FAIL'}  {name:58s} | expected: {expected:50s} | observed: {observed}",
              flush=True)
    shutil.rmtree(_TMP, ignore_errors=True)
    print(f"{failed} failing case(s)")
    return failed


if __name__ == "__main__":
    sys.exit(main())
