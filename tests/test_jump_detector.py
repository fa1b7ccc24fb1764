"""The jump detector on the measurement (exotherm.task.jump): hand-worked flags, NumPy == JAX."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from exotherm.model import integrators
from exotherm.model.params import CSTRParams
from exotherm.safety.shield import jump_seen
from exotherm.task import core, jump
from exotherm.task.config import TaskConfig

TASK = TaskConfig(mode="eval")  # window 60-80
MODEL = CSTRParams()


def test_flag_by_hand():
    det = jump.DetectorState(t=np.int32(10), jumped=np.bool_(False), T_pred=np.float64(360.0))
    assert not jump.flag(det, 369.9, TASK)  # innovation 9.9 K < 10 K
    assert jump.flag(det, 370.1, TASK)  # 10.1 K > 10 K
    assert not jump.flag(det, 340.0, TASK)  # a fall is no jump
    assert jump.flag(det._replace(jumped=np.bool_(True)), 350.0, TASK)  # latched
    assert not jump.flag(det._replace(t=np.int32(80)), 360.0, TASK)  # the jump may still come at step 80
    assert jump.flag(det._replace(t=np.int32(81)), 360.0, TASK)  # past the window: it has come
    assert not jump.flag(jump.init(np), 1e4, TASK)  # nothing predicted before the first decision
    # the shield's detector is this one
    assert bool(jump_seen(jnp.int32(10), jnp.bool_(False), jnp.float32(360.0), jnp.float32(370.1), TASK))


def _measured_episode(k: int, n: int, seed: int = 0):
    """Measurements and PI actions of one NumPy episode with the jump at step ``k``, and the NumPy detector's
    flags and predictions along it."""
    from exotherm.control.pid import PIController

    integrate = integrators.make(TASK.integrator_spec, MODEL, TASK.dt, "numpy")
    pi = PIController.tuned(MODEL, TASK.setpoint_T, TASK.dt)
    noise = np.random.default_rng(seed).standard_normal((n, 2))
    s = core.CSTRState(ca=0.8, T=355.0, prev_action=0.0, t=0, disturbance_step=k)
    det, integral = jump.init(np), pi.initial_integral()
    meas, acts, flags, preds = [], [], [], []
    for t in range(n):
        ca_m, T_m = s.ca + TASK.obs_noise_std[0] * noise[t, 0], s.T + TASK.obs_noise_std[1] * noise[t, 1]
        a, integral = pi.act(T_m, integral)
        a = float(np.clip(a, -1, 1))
        f = jump.flag(det, T_m, TASK)
        det = jump.advance(det, f, ca_m, T_m, a, integrate, MODEL, TASK)
        meas.append((ca_m, T_m)), acts.append(a), flags.append(bool(f)), preds.append(float(det.T_pred))
        s = core.transition(s, a, integrate, MODEL, TASK, np)[0]
    return np.array(meas), np.array(acts), np.array(flags), np.array(preds)


def _jax_detector(meas, acts):
    import jax

    integrate = integrators.make(TASK.integrator_spec, MODEL, TASK.dt, "jax")

    def step(det, xs):
        (ca_m, T_m), a = xs
        f = jump.flag(det, T_m, TASK, jnp)
        det = jump.advance(det, f, ca_m, T_m, a, integrate, MODEL, TASK, jnp)
        return det, (f, det.T_pred)

    m = jnp.asarray(meas, jnp.float32)
    _, (flags, preds) = jax.jit(lambda m, a: jax.lax.scan(step, jump.init(jnp), ((m[:, 0], m[:, 1]), a)))(
        m, jnp.asarray(acts, jnp.float32))
    return np.asarray(flags), np.asarray(preds)


def test_numpy_and_jax_share_the_maths():
    k, n = 63, 90
    meas, acts, f_np, p_np = _measured_episode(k, n)
    f_jx, p_jx = _jax_detector(meas, acts)
    np.testing.assert_array_equal(f_np, f_jx)
    np.testing.assert_allclose(p_np, p_jx, atol=2e-3)  # one float64 step against one float32 step [K]
    # detected at the first measurement after the jump (step k's decision has not seen it), no false alarm
    assert not f_np[:k + 1].any() and f_np[k + 1:].all()
