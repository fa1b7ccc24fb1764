"""Package versions and the source revision recorded with runs, evaluations and reproductions."""

from __future__ import annotations

import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

#: What a training run's meta.json records (the JAX engine's side).
TRAIN_PACKAGES = ("exotherm", "jax", "jaxlib", "optax", "numpy", "gymnasium", "scipy", "pyyaml", "tqdm")
#: What an evaluation's eval/meta.json and a report record.
EVAL_PACKAGES = ("exotherm", "jax", "jaxlib", "numpy", "pandas", "pyarrow", "scipy", "matplotlib", "rliable")
#: The OmniSafe side (Python 3.10 venv, exotherm.omnisafe.train).
OMNISAFE_PACKAGES = ("exotherm", "omnisafe", "torch", "numpy", "gymnasium", "safety-gymnasium", "pandas", "pyyaml")


def package_versions(packages: tuple[str, ...] = TRAIN_PACKAGES) -> dict[str, str]:
    """Python's version and the installed version of each distribution in ``packages``."""
    out = {"python": platform.python_version()}
    for name in packages:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def eval_versions() -> dict[str, str]:
    return package_versions(EVAL_PACKAGES)


def study_versions(ray: bool = False) -> dict[str, str]:
    """Everything a reproduction uses: training and evaluation packages (and Ray)."""
    return package_versions(tuple(dict.fromkeys(TRAIN_PACKAGES + EVAL_PACKAGES + (("ray",) if ray else ()))))


def git_revision() -> dict[str, Any]:
    """The source tree's commit and whether it had uncommitted changes (None outside git)."""
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
        return {"commit": rev, "dirty": bool(dirty)}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


#: The instruction-set flags XLA:CPU compiles for: another set gives other last digits, which training grows.
ISA_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16", "amx_tile")


def cpu_info(cpuinfo: str | Path = "/proc/cpuinfo") -> dict[str, Any]:
    """The CPU's model name and which of :data:`ISA_FLAGS` it has (``None`` values where unreadable).

    Recorded beside the package versions: the same code and packages give bit-different training on a
    CPU with another instruction set (docs/results/quick/recheck-2026-12-25/)."""
    try:
        text = Path(cpuinfo).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return {"model": platform.processor() or None, "isa": None}
    fields: dict[str, str] = {}
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() in ("model name", "flags") and key.strip() not in fields:
            fields[key.strip()] = value.strip()
    flags = set(fields.get("flags", "").split())
    return {"model": fields.get("model name") or platform.processor() or None,
            "isa": [f for f in ISA_FLAGS if f in flags] if flags else None}


def machine() -> dict[str, Any]:
    """What a run records of the machine it ran on: the OS platform string and :func:`cpu_info`."""
    return {"platform": platform.platform(), "cpu": cpu_info()}


def run_meta(algo: str, seed: int, seeds: list[int], extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """A training run's ``meta.json``: algorithm, seeds, versions, git revision, machine, command."""
    return {
        "algo": algo,
        "seed": int(seed),
        "job_seeds": [int(s) for s in seeds],
        "versions": package_versions(),
        "git": git_revision(),
        **machine(),
        "command": sys.argv,
        **(extra or {}),
    }
