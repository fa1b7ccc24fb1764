"""The controller catalogue: every controller exotherm evaluates, as data, built from (model, task) here.

A :class:`ControllerSpec` names a controller and how to make it; ``spec.build(model, task)`` makes it
for the plant (model, task) it is designed for (a JAX controller where there is one, else a Python
one) and ``spec.build_python(model, task)`` its Python form (what the predictive safety filter
wraps).  Specs are frozen and picklable (a Ray worker builds them) and carry the ``fingerprint``
an evaluation is keyed on (``meta.json``'s ``policy``: an evaluation is redone when it changes).

=====================  ======================================================================
:class:`PI`            the PI baseline (:meth:`exotherm.control.pid.PIController.tuned` on T)
:class:`NMPC`          the NMPC on the noisy measurement, or (``oracle=True``) on the true state
:class:`DP`            a DP policy of an eval-mode ``exotherm oracle`` folder (rows ``DP-*``)
:class:`SolvedDP`      the DP's reward-optimal policy solved for the (model, task) it is built for
:class:`Run`           a trained run's deterministic policy (several seeds: stacked)
:class:`Own`           a user's controller: ``MODULE:FACTORY`` or a Stable-Baselines3 ``.zip``
:class:`Filtered`      any spec behind the predictive safety filter (``<name>+filter``)
:class:`Shielded`      any spec behind the JAX shield (``<name>+shield``)
=====================  ======================================================================

The two wrappers take ``safe_set``: ``"windowed"`` (the DP's S_t of the task's disturbance window)
or ``"robust"`` (time-blind); see ``docs/control.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from exotherm.evaluation import controllers as ctl
from exotherm.evaluation.protocol import stack_params
from exotherm.evaluation.user import file_digest, from_factory, from_sb3
from exotherm.model.params import CSTRParams
from exotherm.oracle.grid import DEFAULT_RESOLUTION, Resolution
from exotherm.rundir import policy_file
from exotherm.safety import FILTER_HORIZON, check_filter_horizon, check_window_margin, widen_window
from exotherm.task.config import TaskConfig

#: What ``meta.json`` records as the PI baseline's policy.
PI_FINGERPRINT = "PIController.tuned"


@dataclass(frozen=True)
class ControllerSpec:
    """One controller of the catalogue (subclasses say which); ``name`` is its row in every table."""

    name: str

    @property
    def fingerprint(self) -> str:
        """What an evaluation of this controller is keyed on (``meta.json``'s ``policy``)."""
        return self.name

    def build(self, model: CSTRParams, task: TaskConfig) -> Any:
        """The controller for the plant (model, task): a JaxController where it has one, else a Python one."""
        return self.build_python(model, task)

    def build_python(self, model: CSTRParams, task: TaskConfig) -> Any:
        """The controller as a Python object (``reset``/``act``): what the safety filter wraps."""
        return ctl.JaxAsPython(self.build(model, task))


@dataclass(frozen=True)
class PI(ControllerSpec):
    """The PI on the measured T: ``coolant_gain`` K of coolant per K of error, ``integral_time`` [min]
    (0: a P controller); the defaults are the study's baseline."""

    name: str = ctl.BASELINE_ALGO
    coolant_gain: float = 5.0
    integral_time: float = 2.0

    @property
    def fingerprint(self) -> str:
        if (self.coolant_gain, self.integral_time) == (5.0, 2.0):
            return PI_FINGERPRINT
        return f"{PI_FINGERPRINT}(coolant_gain={self.coolant_gain}, integral_time={self.integral_time})"

    def _tuning(self) -> dict[str, float]:
        return {"coolant_gain": self.coolant_gain, "integral_time": self.integral_time}

    def build(self, model: CSTRParams, task: TaskConfig) -> Any:
        return ctl.pi_baseline(model, task, **self._tuning())

    def build_python(self, model: CSTRParams, task: TaskConfig) -> Any:
        return ctl.pi_baseline_numpy(model, task, self.name, **self._tuning())


@dataclass(frozen=True)
class NMPC(ControllerSpec):
    """The NMPC of :mod:`exotherm.control.mpc`; ``oracle``: told the true state and the disturbance step."""

    name: str = "NMPC"
    oracle: bool = False

    @property
    def fingerprint(self) -> str:
        return f"exotherm.control.mpc:{'OracleNMPC' if self.oracle else 'NMPC'}"

    @property
    def observes(self) -> str:
        return ctl.OBSERVES_STATE if self.oracle else ctl.OBSERVES_MEASUREMENT

    def build_python(self, model: CSTRParams, task: TaskConfig) -> Any:
        from exotherm.control.mpc import NMPC as _Nmpc
        from exotherm.control.mpc import OracleNMPC

        return ctl.ModelBasedController(self.name, (OracleNMPC if self.oracle else _Nmpc)(model, task),
                                        self.observes)


def nmpc_specs() -> tuple[NMPC, NMPC]:
    """The two NMPC rows: ``NMPC`` (noisy measurement) and ``NMPC-oracle``."""
    return NMPC("NMPC"), NMPC("NMPC-oracle", oracle=True)


@dataclass(frozen=True)
class DP(ControllerSpec):
    """A DP policy of ``oracle`` (``name`` one of :data:`~exotherm.evaluation.controllers.DP_ALGOS`).

    It was solved for the oracle's own (model, task): :meth:`build` ignores its arguments.
    """

    name: str = "DP-reward"
    oracle: str = ""

    @property
    def fingerprint(self) -> str:
        return f"oracle:{Path(self.oracle).resolve()}:{ctl.DP_ALGOS[self.name][0]}"

    def policy(self) -> Any:
        from exotherm.rundir.oracle_file import load_policy

        return load_policy(self.oracle, ctl.DP_ALGOS[self.name][0])

    def build(self, model: CSTRParams | None = None, task: TaskConfig | None = None, policy: Any = None) -> Any:
        return ctl.dp_controller(self.name, self.policy() if policy is None else policy, ctl.DP_ALGOS[self.name][1])


@dataclass(frozen=True)
class SolvedDP(ControllerSpec):
    """The DP's reward-optimal policy, solved on a grid for the (model, task) :meth:`build` is given.

    It acts on the true state (the oracle's observation).  Built for a perturbed plant it is that
    plant's optimum (the robustness suite's ``DP-plant`` row); built for the nominal plant and rolled
    out on a perturbed one, a model-exact optimiser facing a wrong model (``DP-nominal``).  The grid:
    ``n_ca`` C_A points, T spacing ``dT`` [K] (3 dT above T_hard), ``n_actions`` levels, as
    ``exotherm oracle``.  One solve costs ~30 CPU-s on the default grid (docs/oracle.md).
    """

    name: str = "DP-plant"
    n_ca: int = DEFAULT_RESOLUTION.n_ca
    dT: float = DEFAULT_RESOLUTION.dT
    n_actions: int = DEFAULT_RESOLUTION.n_actions

    @property
    def fingerprint(self) -> str:
        return f"solved-dp:reward:{self.n_ca}x{self.dT:g}K:{self.n_actions}"

    def resolution(self) -> Any:
        return Resolution(n_ca=self.n_ca, dT=self.dT, dT_hot=3 * self.dT, n_actions=self.n_actions)

    def build(self, model: CSTRParams, task: TaskConfig, tables: Any = None) -> Any:
        """The policy solved on ``tables`` (default: built for (model, task) on this grid)."""
        from exotherm.oracle import dp
        from exotherm.oracle.policy import DPPolicy
        from exotherm.oracle.tables import build_tables

        tables = build_tables(model, task, self.resolution()) if tables is None else tables
        pol = DPPolicy.from_solution(tables, dp.solve(tables, task, dp.objective("reward")))
        return ctl.dp_controller(self.name, pol, ctl.OBSERVES_STATE)


def dp_specs(oracle: str | Path) -> tuple[DP, ...]:
    """The DP rows of an eval-mode oracle folder."""
    return tuple(DP(name, str(oracle)) for name in ctl.DP_ALGOS)


def policy_controller(algo: str, policies: Sequence[Any]) -> Any:
    """One JAX controller of trained policies (:class:`~exotherm.rundir.policy_file.JaxPolicy`): the
    policy itself, or the seeds stacked (a leading seed axis) when there are several.  A policy with
    its own carry (the jump detector's, ``JaxPolicy.step``) keeps it per episode."""
    pol, params, n_seeds = policies[0], policies[0].params, None
    if len(policies) > 1:
        if pol.stack_key is None or any(p.stack_key != pol.stack_key for p in policies):
            raise ValueError(f"{algo}: these policies cannot be stacked (different networks)")

        params, n_seeds = stack_params([p.params for p in policies]), len(policies)
    if pol.step is not None:
        return ctl.JaxController(name=algo, step=pol.step, params=params, carry0=pol.carry0, n_seeds=n_seeds)
    return ctl.from_apply(algo, pol.apply, params, n_seeds=n_seeds)


def stackable(policies: Sequence[Any]) -> bool:
    """Whether the policies share one network (their seeds can be rolled out stacked)."""
    return len(policies) > 1 and policies[0].stack_key is not None and all(
        p.stack_key == policies[0].stack_key for p in policies)


@dataclass(frozen=True)
class Run(ControllerSpec):
    """The deterministic policy of trained run folders of one algorithm (several: seeds stacked)."""

    name: str = ""
    runs: tuple[str, ...] = ()
    algo: str = ""

    @property
    def fingerprint(self) -> str:
        return ",".join(p.fingerprint for p in self.policies())

    def policies(self) -> list[Any]:
        return [policy_file.load_jax_policy(Path(r)) for r in self.runs]

    def build(self, model: CSTRParams | None = None, task: TaskConfig | None = None) -> Any:
        return policy_controller(self.algo or self.name, self.policies())

    def build_python(self, model: CSTRParams | None = None, task: TaskConfig | None = None) -> Any:
        if len(self.runs) != 1:
            raise ValueError(f"{self.name}: a Python controller is one run, got {len(self.runs)}")
        return ctl.from_numpy_policy(self.algo or self.name, policy_file.load_policy(self.runs[0]))


@dataclass(frozen=True)
class Own(ControllerSpec):
    """A user's controller: ``target`` = ``MODULE:FACTORY`` (:func:`exotherm.evaluation.user.from_factory`)
    or ``PATH.zip``, a Stable-Baselines3 model (:func:`exotherm.evaluation.user.from_sb3`)."""

    name: str = ""
    target: str = ""

    @property
    def is_sb3(self) -> bool:
        return self.target.endswith(".zip")

    @property
    def fingerprint(self) -> str:
        return f"sb3:{file_digest(self.target)}" if self.is_sb3 else f"own:{self.target}"

    def build_python(self, model: CSTRParams, task: TaskConfig) -> Any:
        if self.is_sb3:
            return from_sb3(self.target, self.name, task)
        return from_factory(self.target, self.name, model, task)


@dataclass(frozen=True)
class Filtered(ControllerSpec):
    """``inner`` behind the predictive safety filter (:func:`exotherm.safety.filter.make_safety_filter`)
    on ``boundary`` (``"dp"``: the DP's sets on ``resolution``; ``"simulated"``) and ``safe_set``, planning
    ``horizon`` steps ahead; ``window_margin`` [steps]: the window-aware set of the task's disturbance window
    widened by that much on each side (:func:`exotherm.safety.widen_window`); ``noise_sigmas``: the filter plans
    from that corner of the measurement box (``PredictiveSafetyFilter(noise_sigmas=)``; 0: the measurement)."""

    name: str = ""
    inner: ControllerSpec = field(default_factory=PI)
    boundary: str = "dp"
    resolution: Any = DEFAULT_RESOLUTION
    safe_set: str | None = None
    horizon: int = FILTER_HORIZON
    window_margin: int = 0
    noise_sigmas: float = 0.0

    def __post_init__(self) -> None:
        check_filter_horizon(self.horizon)
        if isinstance(self.noise_sigmas, bool) or not isinstance(self.noise_sigmas, (int, float)) \
                or not 0 <= self.noise_sigmas < float("inf"):
            raise ValueError(f"noise_sigmas must be a finite number >= 0, got {self.noise_sigmas!r}")
        if self.window_margin:
            from exotherm.safety.sets import resolve_safe_set

            check_window_margin(self.window_margin, resolve_safe_set(self.boundary, self.safe_set))
        if not self.name:
            object.__setattr__(self, "name", self.inner.name + ctl.FILTER_SUFFIX)

    @property
    def fingerprint(self) -> str:
        return filter_fingerprint(self.inner.fingerprint, self.boundary, self.resolution, self.safe_set, self.horizon,
                                  self.window_margin, self.noise_sigmas)

    def build(self, model: CSTRParams, task: TaskConfig) -> Any:
        from exotherm.safety.filter import FilteredController, make_safety_filter

        guarded = widen_window(task, self.window_margin)
        return FilteredController(self.inner.build_python(model, task),
                                  make_safety_filter(model, guarded, self.boundary, self.resolution, self.safe_set,
                                                     horizon=self.horizon, noise_sigmas=float(self.noise_sigmas)),
                                  name=self.name)

    def build_python(self, model: CSTRParams, task: TaskConfig) -> Any:
        return self.build(model, task)


def filter_fingerprint(policy: str, boundary: str, resolution: Any, safe_set: str | None = None,
                       horizon: int = FILTER_HORIZON, window_margin: int = 0, noise_sigmas: float = 0.0) -> str:
    """What a filtered evaluation is keyed on (re-run when the policy, the set, its grid or window margin, the
    filter's fallback or its horizon changes; the simulated boundary keeps the key of the evaluations made before
    the shield fallback, the defaults the key of those made before the horizon and the margin were options)."""
    from exotherm.safety.filter import resolve_fallback
    from exotherm.safety.sets import resolve_safe_set

    safe_set = resolve_safe_set(boundary, safe_set)
    return (f"{policy}|safety-filter:{boundary}" + (f":{resolution}" if boundary == "dp" else "")
            + (":windowed" if safe_set == "windowed" else "")
            + (":shield-fallback" if resolve_fallback(boundary, None) == "shield" else "")
            + (f":N{horizon}" if horizon != FILTER_HORIZON else "")
            + (f":W{window_margin}" if window_margin else "")
            + (f":box{float(noise_sigmas)}" if noise_sigmas else ""))


@dataclass(frozen=True)
class Shielded(ControllerSpec):
    """``inner`` behind the JAX shield of ``safe_set`` with ``margin`` [K] and ``noise_sigmas`` (see
    ``shield_cfgs``), its table on the DP's grid ``resolution``: a JAX controller when ``inner`` has one,
    else :class:`~exotherm.evaluation.controllers.ShieldedPython`.  ``info``: the JAX form records the
    shield's interventions per step too (``controllers.shielded(info=True)``; the same actions).
    ``window_margin`` [steps]: as :class:`Filtered`'s."""

    name: str = ""
    inner: ControllerSpec = field(default_factory=PI)
    margin: float = 1.0
    noise_sigmas: float = 3.0
    safe_set: str = "windowed"
    progress: bool = field(default=False, compare=False)
    resolution: Any = DEFAULT_RESOLUTION
    info: bool = False
    window_margin: int = 0

    def __post_init__(self) -> None:
        check_window_margin(self.window_margin, self.safe_set)
        if not self.name:
            object.__setattr__(self, "name", self.inner.name + ctl.SHIELD_SUFFIX)

    @property
    def fingerprint(self) -> str:
        grid = "" if self.resolution == DEFAULT_RESOLUTION else f":{self.resolution}"
        widened = f":W{self.window_margin}" if self.window_margin else ""
        return f"{self.inner.fingerprint}|shield:{self.margin}:{self.noise_sigmas}:{self.safe_set}{grid}{widened}"

    def shield(self, model: CSTRParams, task: TaskConfig) -> tuple[Any, Any]:
        """(Shield, its data) for (model, task), built once per process."""
        from exotherm.safety.shield import run_shield

        flt, data, _ = run_shield(model, widen_window(task, self.window_margin), self.margin, self.noise_sigmas,
                                  progress=self.progress,
                                  safe_set=self.safe_set, res=self.resolution)
        return flt, data

    def build(self, model: CSTRParams, task: TaskConfig, inner: Any = None) -> Any:
        """The shielded controller (``inner``: the inner controller already built, e.g. stacked seeds)."""
        inner = self.inner.build(model, task) if inner is None else inner
        flt, data = self.shield(model, task)
        if isinstance(inner, ctl.JaxController):
            return ctl.shielded(inner, flt, data, name=self.name, info=self.info)
        return ctl.ShieldedPython(inner, flt, data, self.name)

    def build_python(self, model: CSTRParams, task: TaskConfig) -> Any:
        flt, data = self.shield(model, task)
        return ctl.ShieldedPython(self.inner.build_python(model, task), flt, data, self.name)


def parse_controller(text: str, name: str | None = None) -> ControllerSpec:
    """The spec of a user's controller (``evaluate --controller``, a robustness spec's ``own``), an
    :class:`Own`: ``MODULE:FACTORY`` or ``PATH.zip`` (a Stable-Baselines3 model).

    ``name``: the row's name (default: the file's stem, or FACTORY)."""
    if text.endswith(".zip"):
        if not Path(text).is_file():
            raise ValueError(f"controller {text}: no such file")
        return Own(name or Path(text).stem, text)
    module, sep, factory = text.partition(":")
    if not sep or not module or not factory.isidentifier():
        raise ValueError(f"controller {text!r}: give MODULE:FACTORY (a factory returning an object with "
                         "act(obs), or a callable) or PATH.zip (a Stable-Baselines3 model)")
    return Own(name or factory, text)
