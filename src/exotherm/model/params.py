"""Physical parameters of the exothermic CSTR (equations 11-13 of the paper).

The paper states none of them; the defaults are the classic first-order,
irreversible, exothermic CSTR of Seborg et al. / Henson & Seborg (1997), the
same values PC-Gym and APMonitor use.  See ``docs/model.md``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CSTRParams:
    """Reactor constants, each in the unit its comment gives."""

    q: float = 100.0  # feed flow rate [L/min]
    V: float = 100.0  # reactor volume [L]
    C_Af: float = 1.0  # feed concentration of A [mol/L]
    T_f: float = 350.0  # feed temperature [K]
    k0: float = 7.2e10  # Arrhenius pre-exponential factor [1/min]
    E_over_R: float = 8750.0  # activation energy over gas constant [K]
    delta_H: float = -5.0e4  # heat of reaction [J/mol] (negative: exothermic)
    rho: float = 1000.0  # density [g/L]
    Cp: float = 0.239  # heat capacity [J/(g K)]
    UA: float = 5.0e4  # heat-transfer coefficient times area [J/(min K)]
    Tc_min: float = 240.0  # lowest coolant temperature (action -1) [K]
    Tc_max: float = 380.0  # highest coolant temperature (action +1) [K]

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.generic):  # np.float32, np.int64: the Python number they hold
                v = v.item()
                object.__setattr__(self, f.name, v)
            if not isinstance(v, (int, float)) or isinstance(v, bool):
                raise ValueError(f"CSTRParams.{f.name} must be a number, got {v!r}")
            if v != v or v in (float("inf"), float("-inf")):
                raise ValueError(f"CSTRParams.{f.name} must be finite, got {v!r}")
        for name in ("q", "V", "C_Af", "T_f", "k0", "E_over_R", "rho", "Cp", "UA"):
            if getattr(self, name) <= 0:
                raise ValueError(f"CSTRParams.{name} must be > 0, got {getattr(self, name)!r}")
        if self.Tc_min >= self.Tc_max:
            raise ValueError(
                f"CSTRParams.Tc_min ({self.Tc_min}) must be < Tc_max ({self.Tc_max})"
            )

    def replace(self, **changes: float) -> CSTRParams:
        """A copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise ValueError(f"unknown CSTRParams field(s): {sorted(unknown)}")
        return dataclasses.replace(self, **changes)
