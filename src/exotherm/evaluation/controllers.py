"""What the protocol evaluates: a controller, as JAX functions or as a Python object.

Two kinds, one protocol (:func:`exotherm.evaluation.protocol.rollout` takes either, on the
same scenarios, with the same metrics):

* :class:`JaxController` -- pure JAX functions ``step(params, carry, obs) -> (action, carry)``
  on ONE observation; the evaluator vmaps it over episodes (and over stacked seeds), jits it
  and scans the horizon.  Trained policies (:func:`from_apply`) and the PI baseline
  (:func:`pi_baseline`) are of this kind.
* :class:`PythonController` -- any object with ``name``, ``reset(episode, scenarios)`` and
  ``act(obs) -> action``, free to hold state and to call non-JAX code (a CasADi NMPC, a DP
  table lookup, a safety filter around another controller).  It is run by a NumPy loop, one
  episode after the other, on the NumPy integrator the task selects.

Either kind says what it observes with ``observes``:

* ``"measurement"`` (:data:`OBSERVES_MEASUREMENT`, the default): the task's noisy observation
  [C_A, T] (+ a_{t-1} when the task observes it), as the RL agents see it.
* ``"state"`` (:data:`OBSERVES_STATE`): an oracle's view, the true state
  :func:`state_observation` = [C_A, T, t, disturbed] where ``disturbed`` is 1.0 once the
  +20 K jump has happened (t > disturbance step: the jump is applied at the start of step
  ``disturbance_step``, so at that step's decision it has not happened yet).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from types import ModuleType
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from exotherm.control.pid import PIController
from exotherm.model.params import CSTRParams
from exotherm.task import core
from exotherm.task.config import TaskConfig

if TYPE_CHECKING:
    from exotherm.evaluation.scenarios import Scenarios

Array = Any

BASELINE_ALGO = "PI"
OBSERVES_MEASUREMENT = "measurement"
OBSERVES_STATE = "state"
OBSERVES = (OBSERVES_MEASUREMENT, OBSERVES_STATE)


def state_observation(state: core.CSTRState, xp: ModuleType = np) -> Array:
    """The oracle's observation of the true state: [C_A, T, t, disturbed] (shape (..., 4))."""
    disturbed = (state.t > state.disturbance_step).astype(xp.result_type(state.T))
    t = xp.asarray(state.t).astype(xp.result_type(state.T))
    return xp.stack([state.ca, state.T, t, disturbed], axis=-1)


def observation(observes: str, state: core.CSTRState, noise: Array, task: TaskConfig, xp: ModuleType = np) -> Array:
    """What a controller with ``observes`` sees in ``state`` (float32)."""
    if observes == OBSERVES_STATE:
        return state_observation(state, xp).astype(xp.float32)
    return core.observe(state, noise, task, xp).astype(xp.float32)


def check_observes(observes: str, name: str) -> str:
    if observes not in OBSERVES:
        raise ValueError(f"controller {name!r}: observes must be one of {OBSERVES}, got {observes!r}")
    return observes


@dataclass(frozen=True)
class JaxController:
    """A deterministic closed-loop controller as pure JAX functions.

    ``step(params, carry, obs) -> (action (act_dim,), carry)`` acts on ONE observation
    (the evaluator vmaps it); ``carry0`` is the per-episode initial internal state (``()``
    for a memoryless policy).  A step may return ``(action, carry, info)`` with ``info`` a dict of
    the protocol's ``STEP_INFO_KEYS`` (scalars): the rollout keeps them as rows ``info_<key>``.
    ``params`` carries a leading seed axis when ``n_seeds`` is not None (policies of several seeds
    stacked and vmapped together).
    """

    name: str
    step: Callable[[Any, Any, Array], tuple[Array, Any]]
    params: Any = ()
    carry0: Any = ()
    n_seeds: int | None = None
    observes: str = OBSERVES_MEASUREMENT

    def __post_init__(self) -> None:
        check_observes(self.observes, self.name)


#: The JAX kind keeps the name the evaluator has always used.
Controller = JaxController


@runtime_checkable
class PythonController(Protocol):
    """A controller as a Python object (stateful, any library), run by the NumPy rollout.

    ``reset(episode, scenarios)`` is called before each episode (``scenarios`` holds its
    initial state, disturbance step and noise, should a controller want them; an honest one
    does not look); ``act(obs)`` returns the normalised action (a float or shape (1,)) for
    one observation of shape (obs_dim,) -- or (4,) when ``observes == "state"``.  An object
    without an ``observes`` attribute observes the measurement.
    """

    name: str

    def reset(self, episode: int, scenarios: Scenarios) -> None: ...

    def act(self, obs: np.ndarray) -> Any: ...


def observes_of(controller: Any) -> str:
    return check_observes(getattr(controller, "observes", OBSERVES_MEASUREMENT), getattr(controller, "name", "?"))


# ----------------------------------------------------------------------------- JAX controllers

_STEP_CACHE: dict[Any, Callable] = {}


def _memoryless_step(apply: Callable[[Any, Array], Array], params: Any, carry: Any, obs: Array):
    return apply(params, obs[None])[0], carry


def from_apply(name: str, apply: Callable[[Any, Array], Array], params: Any = (),
               n_seeds: int | None = None, observes: str = OBSERVES_MEASUREMENT) -> JaxController:
    """A controller from a batched pure policy ``apply(params, obs_batch) -> action_batch``."""
    if apply not in _STEP_CACHE:  # one step function per apply, so that the jitted rollout is reused
        _STEP_CACHE[apply] = partial(_memoryless_step, apply)
    return JaxController(name=name, step=_STEP_CACHE[apply], params=params, n_seeds=n_seeds, observes=observes)


def from_act(name: str, act: Callable[[Array], Array], observes: str = OBSERVES_MEASUREMENT) -> JaxController:
    """A controller from a pure JAX function ``act(obs_batch) -> action_batch`` (no parameters)."""
    return from_apply(name, partial(_call_act, act), observes=observes)


def _call_act(act: Callable[[Array], Array], params: Any, obs: Array) -> Array:
    return act(obs)


def _pi_step(pi: Any, params: Any, integral: Array, obs: Array):
    import jax.numpy as jnp

    a, integral = pi.act(obs[1], integral, xp=jnp)
    return jnp.reshape(a, (1,)), integral


def _pi(model: CSTRParams, task: TaskConfig, **tuning: float) -> Any:
    return PIController.tuned(model, task.setpoint_T, task.dt, **tuning)


def pi_baseline(model: CSTRParams, task: TaskConfig, **tuning: float) -> JaxController:
    """The classical reference: :meth:`PIController.tuned` acting on the measured T."""
    import jax.numpy as jnp

    pi = _pi(model, task, **tuning)
    if pi not in _STEP_CACHE:
        _STEP_CACHE[pi] = partial(_pi_step, pi)
    return JaxController(name=BASELINE_ALGO, step=_STEP_CACHE[pi], carry0=jnp.zeros((), jnp.float32))


# ----------------------------------------------------------------------------- Python controllers


class PIBaselineNumpy:
    """The PI baseline as a stateful Python controller (the NumPy twin of :func:`pi_baseline`)."""

    observes = OBSERVES_MEASUREMENT

    def __init__(self, model: CSTRParams, task: TaskConfig, name: str = BASELINE_ALGO, **tuning: float):
        self.name = name
        self.pi = _pi(model, task, **tuning)
        self.integral = self.pi.initial_integral()

    def reset(self, episode: int, scenarios: Scenarios) -> None:
        self.integral = self.pi.initial_integral()

    def act(self, obs: np.ndarray) -> np.ndarray:
        a, self.integral = self.pi.act(obs[1], self.integral)
        return np.reshape(a, (1,))


def pi_baseline_numpy(model: CSTRParams, task: TaskConfig, name: str = BASELINE_ALGO,
                      **tuning: float) -> PIBaselineNumpy:
    return PIBaselineNumpy(model, task, name, **tuning)


class NumpyPolicyController:
    """A trained policy (:class:`exotherm.rundir.policy_file.Policy`, NumPy) as a Python controller."""

    observes = OBSERVES_MEASUREMENT

    def __init__(self, name: str, policy: Any):
        self.name, self.policy = name, policy

    def reset(self, episode: int, scenarios: Scenarios) -> None:
        reset = getattr(self.policy, "reset", None)  # a policy with memory (the jump detector) starts afresh
        if reset is not None:
            reset()

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.policy.mean_action(obs)


def from_numpy_policy(name: str, policy: Any) -> NumpyPolicyController:
    return NumpyPolicyController(name, policy)


# ----------------------------------------------------------------------------- DP policies (exotherm.oracle)

DP_ALGOS = {"DP-reward": ("reward", OBSERVES_STATE), "DP-cost": ("cost", OBSERVES_STATE),
            "DP-reward-obs": ("reward", OBSERVES_MEASUREMENT)}


def _dp_state_step(pol: Any, tabs: Any, carry: Any, obs: Array):
    return pol.act(obs[0:1], obs[1:2], obs[2:3], obs[3:4], tabs), carry


def _dp_measured_step(pol: Any, tabs: Any, carry: Any, obs: Array):
    from exotherm.oracle.tables import dp_task
    from exotherm.safety.shield import jump_seen, predict_T

    t, flag, T_pred = carry
    flag = jump_seen(t, flag, T_pred, obs[1], pol.task)
    a = pol.act(obs[0:1], obs[1:2], t[None], flag[None], tabs)
    T_next = predict_T(obs[0:1], obs[1:2], a, pol.model, dp_task(pol.task))
    return a, (t + 1, flag, T_next[0])


def dp_controller(name: str, pol: Any, observes: str) -> JaxController:
    """A DP policy (:class:`exotherm.oracle.policy.DPPolicy`) as a controller.

    ``observes="state"``: the oracle, acting on the true [C_A, T, t, disturbed].  ``"measurement"``:
    the same policy on the noisy measurement (certainty equivalence), counting its own steps and
    detecting the jump as a measured T more than ``exotherm.safety.shield.JUMP_DETECT_K`` above its one-step
    prediction.
    """
    import jax.numpy as jnp

    check_observes(observes, name)
    key = (pol, observes)
    if key not in _STEP_CACHE:
        _STEP_CACHE[key] = partial(_dp_state_step if observes == OBSERVES_STATE else _dp_measured_step, pol)
    carry0: Any = ()
    if observes == OBSERVES_MEASUREMENT:
        carry0 = (jnp.zeros((), jnp.int32), jnp.zeros((), bool), jnp.full((), jnp.inf, jnp.float32))
    return JaxController(name=name, step=_STEP_CACHE[key], params=pol.tabs, carry0=carry0, observes=observes)


#: Row-name suffixes of a controller behind the JAX shield / the predictive safety filter.
SHIELD_SUFFIX = "+shield"
FILTER_SUFFIX = "+filter"


def _shielded_step(inner: Callable, shield: Any, params: Any, carry: Any, obs: Array):
    a, carry, _ = _shielded_step_info(inner, shield, params, carry, obs)  # the record is traced away
    return a, carry


def _shielded_step_info(inner: Callable, shield: Any, params: Any, carry: Any, obs: Array):
    import jax.numpy as jnp

    p, data = params
    c, s = carry
    a, c = inner(p, c, obs)
    a, s, delta = shield.apply(data, s, obs, a)
    return a, (c, s), {"intervened": (delta > 0).astype(jnp.float32), "delta": delta,
                       "fallback": jnp.zeros((), jnp.float32)}


def shielded(controller: JaxController, shield: Any, data: Any, name: str | None = None,
             info: bool = False) -> JaxController:
    """``controller`` behind the JAX shield (:class:`exotherm.safety.shield.Shield`), named ``name``
    (default ``<name>+shield``).

    The shield observes the measurement, as in shielded training; ``data`` is broadcast over the
    controller's stacked seeds.  ``info``: the step also returns the shield's record (intervened,
    delta = |a - a_inner|, fallback 0), which the JAX rollout keeps as ``info_*`` rows: the episode
    table then has the Python rollout's interventions columns (the actions are the same).
    """
    import jax
    import jax.numpy as jnp

    if controller.observes != OBSERVES_MEASUREMENT:
        raise ValueError(f"controller {controller.name!r}: the shield acts on the measurement, not the true state")
    key = (controller.step, shield, info)
    if key not in _STEP_CACHE:
        _STEP_CACHE[key] = partial(_shielded_step_info if info else _shielded_step, controller.step, shield)
    state0 = shield.init(data)  # the initial carry is shared by the seeds (not stacked)
    if controller.n_seeds is not None:
        data = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (controller.n_seeds, *x.shape)), data)
    return JaxController(name=name or controller.name + SHIELD_SUFFIX, step=_STEP_CACHE[key],
                         params=(controller.params, data), carry0=(controller.carry0, state0),
                         n_seeds=controller.n_seeds)


# ----------------------------------------------------------------------------- model-based controllers (control/)

class ModelBasedController:
    """An NMPC of :mod:`exotherm.control.mpc` (or anything with its ``reset``/``act``) as a Python controller.

    ``observes="state"``: the oracle variant, told the scenario's disturbance step at reset and acting
    on the true [C_A, T]; otherwise it acts on the noisy measurement, as the RL agents do.
    """

    def __init__(self, name: str, controller: Any, observes: str = OBSERVES_MEASUREMENT):
        self.name, self.controller, self.observes = name, controller, check_observes(observes, name)

    def reset(self, episode: int, scenarios: Scenarios) -> None:
        if self.observes == OBSERVES_STATE:
            self.controller.reset(disturbance_step=int(scenarios.disturbance_step[episode]))
        else:
            self.controller.reset()

    def act(self, obs: np.ndarray) -> np.ndarray:
        x = obs[:2] if self.observes == OBSERVES_STATE else obs
        return np.reshape(self.controller.act(x), (1,))

    def step_info(self) -> dict[str, float]:
        """Whether the last ``act`` fell back after a failed solve (a controller with ``record``)."""
        rec = getattr(self.controller, "record", None)
        return {"fallback": float(rec.fallback[-1])} if rec is not None and rec.fallback else {}


class ShieldedPython:
    """A Python controller behind the JAX shield, a = min(a, a_max(C_A, T, t, jumped)), with the protocol's
    step record (intervened, delta = |a - a_inner|) and the shield's own time per call [s] in ``times``."""

    observes = OBSERVES_MEASUREMENT

    def __init__(self, policy: Any, shield: Any, data: Any, name: str) -> None:
        import jax

        if observes_of(policy) != OBSERVES_MEASUREMENT:
            raise ValueError(f"controller {name!r}: the shield acts on the measurement, not the true state")
        self.policy, self.shield, self.data, self.name = policy, shield, data, name
        self._apply = jax.jit(shield.apply)
        self.times: list[float] = []
        self._last: dict = {}

    def reset(self, *args: Any) -> None:
        self.state = self.shield.init(self.data)
        self.policy.reset(*args)

    def act(self, obs: np.ndarray) -> np.ndarray:
        a_in = np.asarray(self.policy.act(obs), np.float32).reshape(1)
        t0 = time.perf_counter()
        a, self.state, delta = self._apply(self.data, self.state, np.asarray(obs, np.float32), a_in)
        a = np.asarray(a, np.float64)
        self.times.append(time.perf_counter() - t0)
        d = float(delta)
        self._last = {"intervened": float(d > 0), "delta": d, "fallback": 0.0}
        return a

    def step_info(self) -> dict[str, float]:
        return self._last


class JaxAsPython:
    """A (single-seed) JAX controller as a Python one, one jitted step per ``act`` (e.g. a DP policy behind
    the predictive safety filter)."""

    def __init__(self, controller: JaxController) -> None:
        import jax

        if controller.n_seeds is not None:
            raise ValueError(f"controller {controller.name!r}: stacked seeds have no Python form; take one seed")
        self.controller, self.name, self.observes = controller, controller.name, controller.observes
        self._step = jax.jit(controller.step)
        self.carry = controller.carry0

    def reset(self, episode: int, scenarios: Scenarios) -> None:
        self.carry = self.controller.carry0

    def act(self, obs: np.ndarray) -> np.ndarray:
        a, self.carry = self._step(self.controller.params, self.carry, np.asarray(obs, np.float32))
        return np.asarray(a, np.float64).reshape(1)
