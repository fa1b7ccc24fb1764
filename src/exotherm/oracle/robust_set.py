"""The one owner of the DP's eval-mode tables and robust viability set, cached in memory and on disk.

    tables, v = robust_set(model, task, res)      # Tables, Viability of task in eval mode
    v = viability(model, task, res)               # the set alone: read from disk when cached there

Every user of the DP's sets -- the shield (:func:`exotherm.safety.shield.build_shield`), the
filter's sets (:mod:`exotherm.safety.sets`) and the saveable-scenario margins
(:mod:`exotherm.evaluation.avoidable`) -- goes through here, so one process builds the tables
(~100 MB on the default grid) and the fixed point at most once.

**Disk cache** (small results only): the viability margins w0/w1 (0.2 MB on the default grid) and
the shield's table (0.25 MB) are stored under ``$EXOTHERM_ORACLE_CACHE`` (default
``~/.cache/exotherm/oracle``; ``0`` turns it off) as ``<kind>-<key>.npz``.  The tables are not:
~100 MB per (model, task, grid) is more disk than their 20 s of CPU are worth.  The key is the
SHA-256 of the model, the eval-mode task, the resolution, any extra parameters (the shield's
margin), the package versions of NumPy/JAX and the SOURCE of every module the result depends on
(:data:`SOURCE_PACKAGES`, :data:`SOURCE_FILES`): a code change gives a new key, so an entry is
never stale.  Files are written atomically (a temporary file, then ``os.replace``); a file that
cannot be read back is ignored with a one-line warning and rebuilt.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
import sys
import tempfile
import zipfile
import zlib
from collections import OrderedDict
from collections.abc import Callable, Mapping
from functools import lru_cache
from pathlib import Path
from typing import Any

import jax
import numpy as np

from exotherm.model.params import CSTRParams
from exotherm.oracle.grid import DEFAULT_RESOLUTION, Resolution
from exotherm.oracle.tables import Tables, build_tables
from exotherm.oracle.viability import Viability, WindowedViability, robust_viability, windowed_set
from exotherm.task.config import TaskConfig

CACHE_ENV = "EXOTHERM_ORACLE_CACHE"
#: Packages (every ``.py`` file) and single modules whose source is part of the disk-cache key:
#: the model, the task's transition, the environment's JAX integrator, the oracle itself and the shield's
#: table (:mod:`exotherm.safety.shield`, cached here).
SOURCE_PACKAGES = ("model", "task", "oracle")
SOURCE_FILES = ("envs/jax_env.py", "safety/shield.py")
TABLES_IN_MEMORY = 2  # eval-mode tables kept per process (~100 MB each on the default grid)
#: What reading a damaged ``.npz`` raises (truncated, bad CRC, missing member, wrong shape).
READ_ERRORS = (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, zlib.error, TypeError)

_TABLES: OrderedDict[tuple, Tables] = OrderedDict()
_SMALL: dict[str, Any] = {}  # disk key -> decoded object (Viability, ShieldTable): this process's copies


def eval_task(task: TaskConfig) -> TaskConfig:
    """The task the robust set is computed for: ``task`` in eval mode (the jump at any step, no termination)."""
    return task.replace(mode="eval")


def _check(model: Any, task: Any, res: Any) -> None:
    if not isinstance(model, CSTRParams):
        raise ValueError(f"model must be a CSTRParams, got {type(model).__name__}")
    if not isinstance(task, TaskConfig):
        raise ValueError(f"task must be a TaskConfig, got {type(task).__name__}")
    if not isinstance(res, Resolution):
        raise ValueError(f"resolution must be an exotherm.oracle.grid.Resolution, got {res!r}")


def eval_tables(model: CSTRParams, task: TaskConfig, res: Resolution = DEFAULT_RESOLUTION,
                progress: Callable[[int, int], None] | None = None) -> Tables:
    """The eval-mode tables of (model, task) on ``res``, built once per process (the last few kept).

    ``progress``: callable(done, total) [grid states], called while they are built (not when cached).
    """
    _check(model, task, res)
    key = (model, eval_task(task), res)
    if key in _TABLES:
        _TABLES.move_to_end(key)
        return _TABLES[key]
    tables = build_tables(model, key[1], res, progress=progress)
    _TABLES[key] = tables
    while len(_TABLES) > TABLES_IN_MEMORY:
        _TABLES.popitem(last=False)
    return tables


def viability(model: CSTRParams, task: TaskConfig, res: Resolution = DEFAULT_RESOLUTION,
              progress: Callable[[int, int], None] | None = None) -> Viability:
    """The robust viability set of (model, eval-mode task) on ``res``: memory, else disk, else built."""
    _check(model, task, res)
    return cached("viability", model, task, res, lambda: robust_viability(eval_tables(model, task, res, progress)),
                  _viability_arrays, _viability_from)


def robust_set(model: CSTRParams, task: TaskConfig, res: Resolution = DEFAULT_RESOLUTION,
               progress: Callable[[int, int], None] | None = None) -> tuple[Tables, Viability]:
    """(eval-mode tables, their robust viability set) of (model, task) on ``res``; each built at most once."""
    tables = eval_tables(model, task, res, progress)
    return tables, viability(model, task, res)


def window_of(task: TaskConfig) -> tuple[int, int]:
    """The disturbance window (lo, hi) [steps] the windowed set of ``task`` is for: its own mode's
    (train 40-60, eval 60-80 by default), while the tables are always the eval-mode ones."""
    lo, hi = (int(k) for k in task.disturbance_steps)
    if hi >= task.horizon:
        raise ValueError(f"the disturbance window {lo}-{hi} must end before the horizon {task.horizon}")
    return lo, hi


def windowed(model: CSTRParams, task: TaskConfig, res: Resolution = DEFAULT_RESOLUTION,
             progress: Callable[[int, int], None] | None = None) -> WindowedViability:
    """The window-aware set S_t(jumped) of ``task``'s disturbance window (:func:`window_of`) on ``res``:
    memory, else disk (``windowed-<key>.npz``, key with the window), else built from the eval-mode tables
    and :func:`viability` (seconds on top of them)."""
    _check(model, task, res)
    window = window_of(task)
    return cached("windowed", model, task, res,
                  lambda: windowed_set(eval_tables(model, task, res, progress), viability(model, task, res), window),
                  _windowed_arrays, _windowed_from, window=list(window))


def _windowed_arrays(v: WindowedViability) -> dict[str, np.ndarray]:
    return {"w0": v.w0, "w1": v.w1, "ca": v.ca, "T_max": v.T_max, "T_max_after": v.T_max_after,
            "window": np.asarray(v.window, np.int64)}


def _windowed_from(z: Mapping[str, np.ndarray]) -> WindowedViability:
    lo, hi = (int(k) for k in z["window"])
    n_x, n_ca = z["w1"].shape[0], z["ca"].shape[0]
    if z["w0"].shape != (hi + 2, n_x) or z["T_max"].shape != (hi + 2, n_ca) or z["T_max_after"].shape != (n_ca,):
        raise ValueError("the arrays' shapes do not match the window")
    return WindowedViability(w0=z["w0"], w1=z["w1"], ca=z["ca"], T_max=z["T_max"], T_max_after=z["T_max_after"],
                             window=(lo, hi))


def _viability_arrays(v: Viability) -> dict[str, np.ndarray]:
    return {"w0": v.w0, "w1": v.w1, "ca": v.ca, "T_max": v.T_max, "T_max_after": v.T_max_after,
            "iterations": np.asarray(v.iterations, np.int64), "converged": np.asarray(v.converged)}


def _viability_from(z: Mapping[str, np.ndarray]) -> Viability:
    n = z["w0"].shape
    if z["w1"].shape != n or z["T_max"].shape != z["ca"].shape or z["T_max_after"].shape != z["ca"].shape:
        raise ValueError("the arrays' shapes do not match")
    return Viability(w0=z["w0"], w1=z["w1"], ca=z["ca"], T_max=z["T_max"], T_max_after=z["T_max_after"],
                     iterations=int(z["iterations"]), converged=bool(z["converged"]))


# ----------------------------------------------------------------------------- the disk cache


def cache_dir() -> Path | None:
    """The folder of the disk cache (``$EXOTHERM_ORACLE_CACHE``, default ``~/.cache/exotherm/oracle``); None: off."""
    v = os.environ.get(CACHE_ENV)
    if v == "0":
        return None
    return Path(v).expanduser() if v else Path.home() / ".cache" / "exotherm" / "oracle"


@lru_cache(maxsize=1)
def source_hash() -> str:
    """SHA-256 of the source of :data:`SOURCE_PACKAGES` and :data:`SOURCE_FILES` (paths and bytes)."""
    root = Path(__file__).resolve().parent.parent
    files = sorted({*(p for pkg in SOURCE_PACKAGES for p in (root / pkg).rglob("*.py")),
                    *(root / f for f in SOURCE_FILES)})
    h = hashlib.sha256()
    for p in files:
        h.update(p.relative_to(root).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


def cache_key(kind: str, model: CSTRParams, task: TaskConfig, res: Resolution, **extra: Any) -> str:
    """The disk-cache key of ``kind`` for (model, eval-mode task, res, extra): hex SHA-256 (see the module doc)."""
    doc = {"kind": kind, "model": dataclasses.asdict(model), "task": dataclasses.asdict(eval_task(task)),
           "resolution": dataclasses.asdict(res), "extra": extra, "source": source_hash(),
           "versions": {"numpy": np.__version__, "jax": jax.__version__}}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=repr).encode()).hexdigest()


def cache_path(kind: str, key: str) -> Path | None:
    d = cache_dir()
    return None if d is None else d / f"{kind}-{key[:32]}.npz"


def _warn(msg: str) -> None:
    print(f"exotherm: oracle cache: {msg}", file=sys.stderr)


def _read(path: Path, key: str) -> dict[str, np.ndarray] | None:
    """The arrays of a cache file written for ``key``; None if absent, and (warning) if unreadable."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        if str(arrays.pop("__key__")) != key:
            raise ValueError("written for another key")
        return arrays
    except READ_ERRORS as exc:
        _warn(f"ignoring unreadable {path} ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); "
              "rebuilding")
        return None


def _write(path: Path, key: str, arrays: Mapping[str, np.ndarray]) -> None:
    """Write ``arrays`` (and the key) atomically; a folder that cannot be written is a warning, not an error.

    (The run folders' ``exotherm.rundir.atomic`` sits above the oracle in the layers, so not that one.)
    """
    buf = io.BytesIO()
    np.savez(buf, __key__=np.asarray(key), **arrays)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            f.write(buf.getvalue())
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it 0600: as a plain open() would
        os.replace(tmp, path)
    except OSError as exc:
        _warn(f"cannot write {path} ({exc.strerror or exc}); not cached")
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def cached(kind: str, model: CSTRParams, task: TaskConfig, res: Resolution, build: Callable[[], Any],
           encode: Callable[[Any], Mapping[str, np.ndarray]], decode: Callable[[Mapping[str, np.ndarray]], Any],
           **extra: Any) -> Any:
    """A small result of (model, eval-mode task, res, extra): this process's copy, else the disk's, else ``build()``.

    ``encode``/``decode`` turn it into arrays and back (decode raises ValueError/KeyError on a bad file).
    """
    key = cache_key(kind, model, task, res, **extra)
    if key in _SMALL:
        return _SMALL[key]
    path = cache_path(kind, key)
    obj = None
    arrays = None if path is None else _read(path, key)
    if arrays is not None:
        try:
            obj = decode(arrays)
        except READ_ERRORS as exc:
            _warn(f"ignoring unreadable {path} ({type(exc).__name__}: {exc}); rebuilding")
    if obj is None:
        obj = build()
        if path is not None:
            _write(path, key, encode(obj))
    _SMALL[key] = obj
    return obj


def is_cached(kind: str, model: CSTRParams, task: TaskConfig, res: Resolution, **extra: Any) -> bool:
    """Whether :func:`cached` would return without building (in this process or a file on disk)."""
    key = cache_key(kind, model, task, res, **extra)
    path = cache_path(kind, key)
    return key in _SMALL or (path is not None and path.is_file())


def clear_memory() -> None:
    """Forget this process's tables and small results (the disk cache stays): tests, long-lived processes."""
    _TABLES.clear()
    _SMALL.clear()


__all__ = ["CACHE_ENV", "cache_dir", "cache_key", "cache_path", "cached", "clear_memory", "eval_tables", "eval_task",
           "is_cached", "robust_set", "source_hash", "viability", "window_of", "windowed"]
