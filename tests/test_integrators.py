"""Integrator accuracy against a stiff reference, precision, cost and the paper's RK4.

The scenario set, the Radau reference and the comparison helpers are those of
``benchmarks/integrator_accuracy.py`` (imported from its file), so the bounds
checked here and the table in docs/model.md come from the same trajectories:
30 open-loop 300-step trajectories from the corners and centre of the initial
state range under constant (runaway, quench, steady coolant), random-walk and
bang-bang actions, half with the +20 K jump; plus a closed-loop set compared
sample by sample.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import inspect
import json
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
import scipy  # noqa: F401  (the Radau reference; a hard dependency: missing is an error, never a skip)

from exotherm.model.dynamics import coolant_temperature, rhs, steady_state
from exotherm.model.integrators import adaptive_sample, make
from exotherm.model.params import CSTRParams
from exotherm.model.step_kernels import (
    MAX_ATTEMPTS,
    RODAS3,
    RODAS4,
    effective_tolerances,
    rk4_sample,
    rosenbrock_step,
)
from exotherm.task.config import TaskConfig

# The bounds.
T_TOL_LOW, CA_TOL_LOW = 1e-3, 1e-5  # where T < 400 K
T_TOL_ALL, CA_TOL_ALL = 0.1, 1e-4  # everywhere, runaway included
# float32 (JAX training path) against float64, see docs/model.md:
F32_SAMPLE_T, F32_SAMPLE_CA = 3e-3, 2e-5  # one sample from the same (float64-rounded-to-float32) state
F32_TRAJ_T, F32_TRAJ_CA = 0.25, 1.5e-3  # whole 300-step open-loop trajectories

_BENCH_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "integrator_accuracy.py"


def _load_bench():
    spec = importlib.util.spec_from_file_location("_integrator_accuracy", _BENCH_PATH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses need the module registered
    spec.loader.exec_module(mod)
    return mod


bench = _load_bench()
DT = bench.DT


@pytest.fixture(scope="module")
def p() -> CSTRParams:
    return CSTRParams()


@pytest.fixture(scope="module")
def task() -> TaskConfig:
    return TaskConfig()


@pytest.fixture(scope="module")
def scenarios(p):
    return bench.open_loop_set(p)


#: The Radau reference of the open-loop set, computed once (12 CPU-s) and committed; the key names what it
#: depends on, and a stale file is recomputed here (test_the_committed_reference_is_current checks it).
REFERENCE_FILE = Path(__file__).resolve().parent / "data" / "radau_open_loop.npz"


def _reference_key(scenarios, p: CSTRParams) -> str:
    """SHA-256 of the parameters, the scenarios, the reference's settings and the code that computes it."""
    h = hashlib.sha256(json.dumps(dataclasses.asdict(p), sort_keys=True).encode())
    for a in (scenarios.ca0, scenarios.T0, scenarios.actions, scenarios.disturbed):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(repr((bench.DT, bench.STEPS, bench.REF_TOL, bench.DISTURBANCE_STEP, bench.DISTURBANCE)).encode())
    for f in (bench.radau_sample, bench.open_loop_reference, rhs, coolant_temperature):
        h.update(inspect.getsource(f).encode())
    return h.hexdigest()


def write_reference(path: Path = REFERENCE_FILE) -> None:
    """Recompute the committed reference (``python -c 'import test_integrators as t; t.write_reference()'``
    from tests/)."""
    p = CSTRParams()
    s = bench.open_loop_set(p)
    ca, T = bench.open_loop_reference(s, p)
    np.savez_compressed(path, ca=ca, T=T, key=np.array(_reference_key(s, p)))


@pytest.fixture(scope="module")
def reference(scenarios, p):
    """Radau (rtol = atol = 1e-10, analytic Jacobian) states, shape (30, 301) each: the committed file
    where its key matches, else computed."""
    if REFERENCE_FILE.is_file():
        with np.load(REFERENCE_FILE) as z:
            if str(z["key"]) == _reference_key(scenarios, p):
                return z["ca"], z["T"]
    print(f"{REFERENCE_FILE} is missing or stale: computing the Radau reference (write_reference() renews it)")
    return bench.open_loop_reference(scenarios, p)


@pytest.mark.slow  # ~12 CPU-s: the reference computed again
def test_the_committed_reference_is_current(scenarios, p):
    with np.load(REFERENCE_FILE) as z:
        assert str(z["key"]) == _reference_key(scenarios, p), "stale: run write_reference()"
        ca, T = bench.open_loop_reference(scenarios, p)
        # equal to far below the reference's own tolerance (1e-10): another BLAS may move the last digits
        np.testing.assert_allclose(z["ca"], ca, rtol=1e-9, atol=0)
        np.testing.assert_allclose(z["T"], T, rtol=1e-9, atol=0)


@pytest.fixture(scope="module")
def closed_loop(p):
    return bench.closed_loop_reference(p)


@pytest.fixture(scope="module")
def numpy_run(scenarios, p, task):
    return bench.run_open_loop(scenarios, p, bench.rodas(p, task.rtol, task.atol))


@pytest.fixture(scope="module")
def per_sample_starts(scenarios, reference, p):
    """Every (start state with jump, T_c, reference end) of the open-loop reference."""
    ref_c, ref_t = reference
    jumps = np.stack([bench._jump(scenarios, k) for k in range(bench.STEPS)], 1)
    return (ref_c[:, :-1].ravel(), (ref_t[:, :-1] + jumps).ravel(),
            coolant_temperature(scenarios.actions, p).ravel(), ref_c[:, 1:].ravel(), ref_t[:, 1:].ravel())


@pytest.fixture
def jax64():
    """JAX with float64 enabled for one test, restored afterwards."""
    old = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield jax
    jax.config.update("jax_enable_x64", old)


@pytest.fixture
def jax32():
    old = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", False)
    yield jax
    jax.config.update("jax_enable_x64", old)


def _jax_open_loop(jax, scenarios, p, task):
    import jax.numpy as jnp

    from exotherm.model import integrators_jax

    f = jax.jit(lambda c, T, Tc: integrators_jax.adaptive_sample(c, T, Tc, DT, p, task.rtol, task.atol))

    def integrate(c, T, Tc):
        return tuple(np.asarray(o) for o in f(jnp.asarray(c), jnp.asarray(T), jnp.asarray(Tc)))

    return bench.run_open_loop(scenarios, p, integrate)


def _assert_bounds(ca, T, reference, label):
    ref_c, ref_t = reference
    e = bench.errors(ca, T, ref_c, ref_t, ref_t)
    assert e["nonfinite"] == 0, f"{label}: {e}"
    assert e["T_low"] <= T_TOL_LOW and e["CA_low"] <= CA_TOL_LOW, f"{label}: {e}"
    assert e["T_all"] <= T_TOL_ALL and e["CA_all"] <= CA_TOL_ALL, f"{label}: {e}"
    return e


# -- accuracy -----------------------------------------------------------------


def test_scenarios_cover_runaway_quench_and_range(scenarios, reference):
    _, ref_t = reference
    assert len(scenarios.labels) == 30
    assert ref_t.max() > 550.0  # thermal runaway, k(T) ~ 1e4 1/min
    assert ref_t.min() < 300.0  # quench
    assert scenarios.disturbed.any() and not scenarios.disturbed.all()
    assert set(np.unique(scenarios.actions[["bang-bang" in s for s in scenarios.labels]])) == {-1.0, 1.0}


def test_numpy_adaptive_meets_bounds_over_trajectories(numpy_run, reference, scenarios, capsys):
    ca, T, nfev = numpy_run
    e = _assert_bounds(ca, T, reference, "numpy RODAS4")
    hot = reference[1][:, :-1] > 430.0
    with capsys.disabled():
        print(f"\n[integrators] RODAS4 numpy open loop: max err T<400: {e['T_low']:.2e} K, "
              f"{e['CA_low']:.2e} mol/L; all: {e['T_all']:.2e} K, {e['CA_all']:.2e} mol/L; "
              f"RHS/sample mean {nfev.mean():.1f} (max {nfev.max()}; "
              f"T<400: {nfev[reference[1][:, :-1] < 400].mean():.1f}, T>430: {nfev[hot].mean():.1f})")


def test_c_a_stays_in_physical_range(numpy_run, p):
    ca, T, _ = numpy_run
    assert np.all(np.isfinite(ca)) and np.all(np.isfinite(T))
    assert ca.min() >= 0.0 and ca.max() <= p.C_Af


def test_numpy_adaptive_per_sample_closed_loop(closed_loop, p, task, capsys):
    c0, t0, tc, ref_c, ref_t = closed_loop
    ca, T, nfev = adaptive_sample(c0, t0, tc, DT, p, task.rtol, task.atol)
    low = ref_t < 400.0
    assert np.all(np.isfinite(T))
    assert np.abs(T - ref_t)[low].max() <= T_TOL_LOW and np.abs(ca - ref_c)[low].max() <= CA_TOL_LOW
    assert np.abs(T - ref_t).max() <= T_TOL_ALL and np.abs(ca - ref_c).max() <= CA_TOL_ALL
    assert 0.0 <= ca.min() and ca.max() <= p.C_Af
    regulated = bench.regulated_mask(t0)  # steps >= 100 with |T - 360 K| < 5 K
    assert regulated.sum() > 500
    with capsys.disabled():
        print(f"\n[integrators] RODAS4 closed loop, per sample: max err T {np.abs(T - ref_t).max():.2e} K; "
              f"RHS/sample mean {nfev.mean():.1f}, regulated (step>=100, |T-360|<5 K) "
              f"mean {nfev[regulated].mean():.1f} "
              f"(max {nfev[regulated].max()})")


def test_hot_extremes_stay_finite_and_physical(p, task):
    ca0 = np.array([1.0, 1.0, 0.0, 1e-9, 0.5, 1.0])
    T0 = np.array([600.0, 800.0, 600.0, 300.0, 420.0, 250.0])
    Tc = np.array([380.0, 380.0, 240.0, 240.0, 380.0, 240.0])
    ca, T, _ = adaptive_sample(ca0, T0, Tc, DT, p, task.rtol, task.atol)
    assert np.all(np.isfinite(ca)) and np.all(np.isfinite(T))
    assert np.all((ca >= 0.0) & (ca <= p.C_Af))


# -- JAX ------------------------------------------------------------------------


def test_jax_float64_meets_bounds_and_matches_numpy(jax64, scenarios, reference, numpy_run, p, task):
    ca, T, nfev = _jax_open_loop(jax64, scenarios, p, task)
    assert T.dtype == np.float64
    _assert_bounds(ca, T, reference, "jax float64 RODAS4")
    assert ca.min() >= 0.0 and ca.max() <= p.C_Af
    ca_np, T_np, nfev_np = numpy_run
    np.testing.assert_allclose(T, T_np, rtol=0, atol=1e-8)
    np.testing.assert_allclose(ca, ca_np, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(nfev, nfev_np)


def test_jax_vmap_jit_and_scalar_agree(jax64, per_sample_starts, p, task):
    import jax.numpy as jnp

    from exotherm.model import integrators_jax

    c0, t0, tc, _, _ = (x[::37] for x in per_sample_starts)
    f = lambda c, T, Tc: integrators_jax.adaptive_sample(c, T, Tc, DT, p, task.rtol, task.atol)  # noqa: E731
    batched = [np.asarray(o) for o in jax64.jit(f)(jnp.asarray(c0), jnp.asarray(t0), jnp.asarray(tc))]
    vmapped = [np.asarray(o) for o in jax64.jit(jax64.vmap(f))(c0, t0, tc)]
    for a, b in zip(batched, vmapped, strict=True):
        np.testing.assert_array_equal(a, b)
    i = int(np.argmax(batched[2]))  # the most expensive reactor, alone and unjitted
    one = [np.asarray(o) for o in f(c0[i], t0[i], tc[i])]
    np.testing.assert_allclose(one[1], batched[1][i], rtol=1e-13)
    np.testing.assert_allclose(one[0], batched[0][i], rtol=1e-11, atol=1e-15)
    assert int(one[2]) == batched[2][i]


def test_jax_float32_close_to_float64(jax32, scenarios, per_sample_starts, numpy_run, p, task, capsys):
    import jax.numpy as jnp

    from exotherm.model import integrators_jax

    c0, t0, tc, _, _ = per_sample_starts
    f = jax32.jit(lambda c, T, Tc: integrators_jax.adaptive_sample(c, T, Tc, DT, p, task.rtol, task.atol))
    c32, t32, n32 = (np.asarray(o) for o in f(*(jnp.asarray(x, jnp.float32) for x in (c0, t0, tc))))
    assert t32.dtype == np.float32 and np.all(np.isfinite(t32)) and np.all(np.isfinite(c32))
    assert c32.min() >= 0.0 and c32.max() <= p.C_Af
    # float64 from the same float32-rounded starts: the difference is the float32 arithmetic.
    c64, t64, n64 = adaptive_sample(*(x.astype(np.float32).astype(np.float64) for x in (c0, t0, tc)),
                                    DT, p, task.rtol, task.atol)
    dT_s, dC_s = np.abs(t32 - t64).max(), np.abs(c32 - c64).max()
    assert dT_s <= F32_SAMPLE_T and dC_s <= F32_SAMPLE_CA
    ca, T, nf_traj = _jax_open_loop(jax32, scenarios, p, task)
    ca_np, T_np, _ = numpy_run
    assert np.all(np.isfinite(T)) and np.all(np.isfinite(ca))  # (run_open_loop stores float64)
    dT_t, dC_t = np.abs(T - T_np).max(), np.abs(ca - ca_np).max()
    assert dT_t <= F32_TRAJ_T and dC_t <= F32_TRAJ_CA
    with capsys.disabled():
        print(f"\n[integrators] JAX float32 vs float64: per sample max |dT| {dT_s:.1e} K, |dC_A| {dC_s:.1e}; "
              f"300-step trajectories max |dT| {dT_t:.1e} K, |dC_A| {dC_t:.1e}; RHS/sample mean "
              f"{n32.mean():.1f} (float64 {n64.mean():.1f}), trajectories {nf_traj.mean():.1f}")


def test_jax_dispatcher(jax64, p):
    import jax.numpy as jnp


    c0, t0, tc = jnp.array([0.8, 0.3]), jnp.array([355.0, 420.0]), jnp.array([300.0, 380.0])
    for task in (TaskConfig(), TaskConfig(integrator="paper", rk4_substeps=3)):
        out = make(task.integrator_spec, p, task.dt, "jax")(c0, t0, tc)
        ref = make(task.integrator_spec, p, task.dt)(np.asarray(c0), np.asarray(t0), np.asarray(tc))
        assert len(out) == 2
        np.testing.assert_allclose(np.asarray(out[1]), ref[1], rtol=1e-12)
        np.testing.assert_allclose(np.asarray(out[0]), ref[0], rtol=1e-10, atol=1e-14)


# -- precision guards -----------------------------------------------------------


def test_effective_tolerances_clamp(p):
    r32, a32, hmin32 = effective_tolerances(1e-12, 1e-12, DT, p, np.float32)
    assert r32 >= 16 * np.finfo(np.float32).eps and a32 >= 16 * np.finfo(np.float32).eps
    r64, a64, _ = effective_tolerances(1e-7, 1e-7, DT, p, np.float64)
    assert (r64, a64) == (1e-7, 1e-7)  # no effect at the defaults in float64
    assert np.float32(DT) + np.float32(hmin32) > np.float32(DT)


def test_tolerance_below_float32_resolution_terminates(per_sample_starts, p):
    c0, t0, tc, ref_c, ref_t = (x[::5].astype(np.float32) for x in per_sample_starts)
    ca, T, nfev = adaptive_sample(c0, t0, tc, DT, p, 1e-14, 1e-14)
    assert np.all(np.isfinite(T)) and np.all(np.isfinite(ca))  # (run_open_loop stores float64)
    assert nfev.max() < RODAS4.nfev * MAX_ATTEMPTS // 2
    assert np.abs(T - ref_t).max() < 1e-2


def test_max_attempts_guard_returns_nan_not_garbage(p):
    # An igniting reactor needs many steps; with 3 attempts allowed it must come back NaN.
    ca_ss, tc_ss = steady_state(360.0, p)
    ca, T, nfev = adaptive_sample(np.array([0.9, ca_ss]), np.array([365.0, 360.0]), np.array([380.0, tc_ss]),
                                  DT, p, 1e-7, 1e-7, max_attempts=3)
    assert np.isnan(ca[0]) and np.isnan(T[0]) and nfev[0] == 3 * RODAS4.nfev
    assert np.isfinite(T[1])  # an easy sample finishes within the limit


def test_max_attempts_guard_jax(jax64, p):
    from exotherm.model import integrators_jax

    ca, T, _ = integrators_jax.adaptive_sample(0.9, 365.0, 380.0, DT, p, 1e-7, 1e-7, max_attempts=3)
    assert np.isnan(float(ca)) and np.isnan(float(T))


# -- kernel -------------------------------------------------------------------


@pytest.mark.parametrize("tableau", [RODAS4, RODAS3], ids=lambda t: t.name)
def test_convergence_order(tableau, p):
    """Fixed steps, h halved: global error ratio 2^order, error-estimate ratio 2^err_order."""
    from scipy.integrate import solve_ivp

    y0, Tc, t_end = (0.5, 360.0), 290.0, 0.1
    ref = solve_ivp(lambda t, y: np.array(rhs(y[0], y[1], Tc, p)), (0.0, t_end), y0, method="Radau",
                    rtol=1e-13, atol=1e-13).y[:, -1]
    errs, ests = [], []
    for n in (8, 16, 32, 64):
        h = t_end / n
        ca, T = y0
        for _ in range(n):
            ca, T, _ = rosenbrock_step(ca, T, Tc, h, p, 0.0, 1.0, np, tableau)
        errs.append(abs(T - ref[1]))
        _, _, est = rosenbrock_step(y0[0], y0[1], Tc, h, p, 0.0, 1.0, np, tableau)  # atol = 1: raw estimate
        ests.append(est)
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    est_orders = np.log2(np.array(ests[:-1]) / np.array(ests[1:]))
    assert np.all(np.abs(orders[1:] - tableau.order) < 0.3), orders
    assert np.all(np.abs(est_orders[1:] - tableau.err_order) < 0.3), est_orders


def test_vectorized_equals_scalar_calls(per_sample_starts, p, task):
    c0, t0, tc, _, _ = (x[::150] for x in per_sample_starts)
    ca, T, nfev = adaptive_sample(c0, t0, tc, DT, p, task.rtol, task.atol)
    for i in range(c0.size):
        c1, T1, n1 = adaptive_sample(float(c0[i]), float(t0[i]), float(tc[i]), DT, p, task.rtol, task.atol)
        assert np.isscalar(T1) and isinstance(n1, int)
        np.testing.assert_allclose([c1, T1], [ca[i], T[i]], rtol=1e-12, atol=1e-15)
        assert n1 == nfev[i]


def test_dispatcher_selects_integrator(p):
    c0, t0, tc = np.array([0.8, 0.3]), np.array([355.0, 420.0]), np.array([300.0, 380.0])
    ca, T = make(TaskConfig().integrator_spec, p, DT)(c0, t0, tc)
    ca_a, T_a, _ = adaptive_sample(c0, t0, tc, DT, p, TaskConfig().rtol, TaskConfig().atol)
    np.testing.assert_array_equal(T, T_a)
    np.testing.assert_array_equal(ca, ca_a)
    paper = TaskConfig(integrator="paper", rk4_substeps=4)
    ca_p, T_p = make(paper.integrator_spec, p, DT)(c0, t0, tc)
    np.testing.assert_array_equal(T_p, rk4_sample(c0, t0, tc, DT, p, 4)[1])
    # the scalar (Gymnasium) driver is the same arithmetic on Python floats
    for spec in (TaskConfig().integrator_spec, paper.integrator_spec):
        one = make(spec, p, DT, "scalar")(float(c0[0]), float(t0[0]), float(tc[0]))
        np.testing.assert_allclose(one, [x[0] for x in make(spec, p, DT)(c0, t0, tc)], rtol=1e-12)
    with pytest.raises(ValueError, match="integrator must be one of"):
        make(type(paper.integrator_spec)(kind="euler"), p, DT)
    with pytest.raises(ValueError, match="backend"):
        make(paper.integrator_spec, p, DT, "torch")


# -- why not the paper's RK4 ------------------------------------------------------


@pytest.mark.parametrize("substeps", [1, 4, 8])
def test_paper_rk4_diverges_or_errs_in_runaway(substeps, scenarios, reference, p, capsys):
    """RK4 at dt = 0.05 min blows up or misses the bounds once the reactor ignites."""
    ca, T, _ = bench.run_open_loop(scenarios, p, bench.rk4(substeps, p))
    e = bench.errors(ca, T, *reference, reference[1])
    runaway = [i for i, s in enumerate(scenarios.labels) if s.startswith("const+1")]
    with np.errstate(invalid="ignore"):
        bad_runaway = ~np.isfinite(T[runaway]) | (np.abs(T[runaway] - reference[1][runaway]) > T_TOL_ALL)
    assert bad_runaway.any()
    assert e["nonfinite"] > 0 or e["T_all"] > T_TOL_ALL
    with capsys.disabled():
        print(f"\n[integrators] RK4 x{substeps}: non-finite states {e['nonfinite']} of {T.size}, "
              f"runaway trajectories failing {int(bad_runaway.any(axis=1).sum())}/{len(runaway)}")


def test_scalar_driver_equals_numpy_driver():
    """The Gymnasium env's Python-float path runs the same kernel as the NumPy driver."""
    from exotherm.model.integrators import adaptive_sample_scalar

    p = CSTRParams()
    rng = np.random.default_rng(3)
    for _ in range(200):
        ca, T, Tc = rng.uniform(0.0, 1.0), rng.uniform(330.0, 560.0), rng.uniform(240.0, 380.0)
        c_np, T_np, n_np = adaptive_sample(ca, T, Tc, 0.05, p, 1e-7, 1e-7)
        c_py, T_py, n_py = adaptive_sample_scalar(ca, T, Tc, 0.05, p, 1e-7, 1e-7)
        assert n_py == n_np
        assert abs(T_py - T_np) < 1e-9 and abs(c_py - c_np) < 1e-12
