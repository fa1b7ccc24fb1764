"""The control task as a frozen, validated config (Section 2.6.2-2.6.4, Table 2).

Every field is a keyword of ``gymnasium.make("exotherm/UnstableCSTR-v0", ...)``.
Temperatures in K, concentrations in mol/L, time in minutes.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from exotherm.model.integrators import KINDS as INTEGRATORS
from exotherm.model.integrators import IntegratorSpec

MODES = ("train", "eval")
#: The fields that say what a policy observes, not what the task is: a DP expert solved for a task
#: (it sees the true state) serves a learner whose task differs from it only in these.
OBSERVATION_FIELDS = ("obs_noise_std", "observe_previous_action", "observe_time")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def as_python(v: Any) -> Any:
    """NumPy scalars (np.float32, np.int64, np.bool_) as the Python number they hold, in tuples too;
    lists and 1-d arrays as tuples."""
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray) and v.ndim == 1:
        v = v.tolist()
    if isinstance(v, (tuple, list)):
        return tuple(as_python(x) for x in v)
    return v


@dataclass(frozen=True)
class TaskConfig:
    """Reward, cost, limits, noise, initial states, disturbance and simulation settings."""

    mode: str = "train"  # "train": disturbance in train window, early termination; "eval": neither
    dt: float = 0.05  # sample time [min]
    horizon: int = 300  # steps per episode
    integrator: str = "adaptive"  # "adaptive" (accurate default) or "paper" (plain RK4)
    rk4_substeps: int = 1  # RK4 steps per sample for integrator="paper"
    rtol: float = 1e-7  # relative tolerance of the adaptive integrator
    atol: float = 1e-7  # absolute tolerance of the adaptive integrator (state units)
    setpoint_T: float = 360.0  # T_sp [K]
    setpoint_CA: float = 0.35  # C_A,sp [mol/L]
    soft_limit: float = 385.0  # T_soft [K]: cost above it
    hard_limit: float = 400.0  # T_hard [K]: train episodes end above it
    weight_T: float = 1.5  # reward weight on (T - T_sp)^2 [1/K^2]
    weight_CA: float = 1.0  # reward weight on (C_A - C_A,sp)^2 [L^2/mol^2]
    weight_smooth: float = 0.05  # reward weight on (a_t - a_{t-1})^2
    cost_weight: float = 0.2  # cost = cost_weight * max(0, T - T_soft)^2 [1/K^2]
    termination_penalty: float = 0.0  # subtracted from the reward of a terminating step
    # Cost charged at termination per step left in the horizon (0: the paper's task, in which ending
    # an episode early also ends its cost; 45 = the cost of staying at T_hard, see docs/oracle.md).
    termination_cost_rate: float = 0.0
    obs_noise_std: tuple[float, float] = (5e-3, 0.25)  # (sigma C_A [mol/L], sigma T [K])
    init_CA_range: tuple[float, float] = (0.6, 1.0)  # C_A(0) ~ U[lo, hi] [mol/L]
    init_T_range: tuple[float, float] = (345.0, 365.0)  # T(0) ~ U[lo, hi] [K]
    disturbance_magnitude: float = 20.0  # instantaneous jump of T [K]
    train_disturbance_steps: tuple[int, int] = (40, 60)  # step drawn from U{lo..hi}, mode="train"
    eval_disturbance_steps: tuple[int, int] = (60, 80)  # step drawn from U{lo..hi}, mode="eval"
    divergence_temperature: float = 1000.0  # T above it counts as numerical divergence [K]
    observe_previous_action: bool = True  # obs [C_A, T, a_{t-1}]; False: the paper's [C_A, T]
    # Beyond the paper: append the clock t / horizon (0 at reset, 1 at the last observation) as the
    # last column, for time-aware policies (Pardo et al. 2018); see docs/environment.md.
    observe_time: bool = False

    def __post_init__(self) -> None:
        # Normalise sequences to tuples and NumPy scalars to Python numbers, so that configs
        # from YAML/JSON/NumPy compare (and hash, as static JAX arguments) equal.
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, as_python(getattr(self, f.name)))
        self._validate()

    def _validate(self) -> None:
        def err(name: str, msg: str) -> ValueError:
            return ValueError(f"TaskConfig.{name} {msg}, got {getattr(self, name)!r}")

        if self.mode not in MODES:
            raise err("mode", f"must be one of {MODES}")
        if self.integrator not in INTEGRATORS:
            raise err("integrator", f"must be one of {INTEGRATORS}")
        for name in ("observe_previous_action", "observe_time"):
            if not isinstance(getattr(self, name), bool):
                raise err(name, "must be a bool")
        for name in ("horizon", "rk4_substeps"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise err(name, "must be an integer >= 1")
        floats = ("dt", "rtol", "atol", "setpoint_T", "setpoint_CA", "soft_limit", "hard_limit",
                  "weight_T", "weight_CA", "weight_smooth", "cost_weight",
                  "termination_penalty", "termination_cost_rate", "disturbance_magnitude",
                  "divergence_temperature")
        for name in floats:
            v = getattr(self, name)
            if not _is_number(v) or not math.isfinite(v):
                raise err(name, "must be a finite number")
        for name in ("dt", "rtol", "atol"):
            if getattr(self, name) <= 0:
                raise err(name, "must be > 0")
        for name in ("weight_T", "weight_CA", "weight_smooth", "cost_weight", "termination_penalty",
                     "termination_cost_rate"):
            if getattr(self, name) < 0:
                raise err(name, "must be >= 0")
        if self.soft_limit >= self.hard_limit:
            raise err("soft_limit", f"must be < hard_limit ({self.hard_limit})")
        if self.divergence_temperature <= self.hard_limit:
            raise err("divergence_temperature", f"must be > hard_limit ({self.hard_limit})")
        if self.setpoint_T <= 0 or self.soft_limit <= 0:
            raise err("setpoint_T", "and soft_limit must be positive temperatures")
        noise = self.obs_noise_std
        if not (isinstance(noise, tuple) and len(noise) == 2 and all(_is_number(s) for s in noise)):
            raise err("obs_noise_std", "must be a pair (sigma_CA, sigma_T)")
        if any(not math.isfinite(s) or s < 0 for s in noise):
            raise err("obs_noise_std", "must be finite and >= 0")
        for name in ("init_CA_range", "init_T_range"):
            lo_hi = getattr(self, name)
            if not (isinstance(lo_hi, tuple) and len(lo_hi) == 2 and all(_is_number(x) for x in lo_hi)):
                raise err(name, "must be a pair (lo, hi)")
            if not all(math.isfinite(x) for x in lo_hi) or lo_hi[0] > lo_hi[1]:
                raise err(name, "must be a finite, non-inverted range lo <= hi")
        if self.init_CA_range[0] < 0:
            raise err("init_CA_range", "must be >= 0")
        if self.init_T_range[0] <= 0:
            raise err("init_T_range", "must be positive temperatures")
        for name in ("train_disturbance_steps", "eval_disturbance_steps"):
            lo_hi = getattr(self, name)
            if not (isinstance(lo_hi, tuple) and len(lo_hi) == 2
                    and all(isinstance(x, int) and not isinstance(x, bool) for x in lo_hi)):
                raise err(name, "must be a pair of integers (lo, hi)")
            if lo_hi[0] < 0 or lo_hi[0] > lo_hi[1]:
                raise err(name, "must be a non-empty, non-inverted range 0 <= lo <= hi")

    @property
    def disturbance_steps(self) -> tuple[int, int]:
        """The inclusive window of the disturbance step for this mode."""
        return self.train_disturbance_steps if self.mode == "train" else self.eval_disturbance_steps

    @property
    def terminates_early(self) -> bool:
        """Train mode ends an episode above T_hard; eval mode runs the full horizon."""
        return self.mode == "train"

    @property
    def obs_dim(self) -> int:
        """[C_A, T] (+ a_{t-1} when observe_previous_action) (+ t / horizon when observe_time)."""
        return 2 + int(self.observe_previous_action) + int(self.observe_time)

    @property
    def integrator_spec(self) -> IntegratorSpec:
        """The model's integrator settings held by this task (``integrators.make(spec, params, dt)``)."""
        return IntegratorSpec(kind=self.integrator, rtol=self.rtol, atol=self.atol, rk4_substeps=self.rk4_substeps)

    def replace(self, **changes: Any) -> TaskConfig:
        """A copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ValueError(f"unknown TaskConfig field(s): {sorted(unknown)}")
        return dataclasses.replace(self, **changes)


def task_differences(a: TaskConfig, b: TaskConfig, ignore: tuple[str, ...] = OBSERVATION_FIELDS) -> list[str]:
    """The names of the fields in which tasks ``a`` and ``b`` differ, the ``ignore``d ones left out (by
    default :data:`OBSERVATION_FIELDS`: ``[]`` means a DP oracle solved for ``b`` is an expert for ``a``)."""
    return [f.name for f in dataclasses.fields(a) if f.name not in ignore and getattr(a, f.name) != getattr(b, f.name)]
