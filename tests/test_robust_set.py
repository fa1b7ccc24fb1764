"""The one owner of the DP's eval-mode tables and robust viability set (oracle/robust_set.py) and its disk cache."""

from __future__ import annotations

import numpy as np
import pytest

from exotherm.model.params import CSTRParams
from exotherm.oracle import robust_set as rs
from exotherm.oracle.grid import Resolution
from exotherm.safety import sets, shield
from exotherm.task.config import TaskConfig

P = CSTRParams()
TASK = TaskConfig()  # train mode: every user asks for the eval-mode set of it
SMALL = Resolution(n_ca=11, dT=4.0, dT_hot=10.0, n_actions=9)  # seconds to build
MARGIN = 1.0


@pytest.fixture
def counted(monkeypatch, tmp_path):
    """The disk cache in tmp_path, an empty memory, and the number of table / fixed-point builds."""
    monkeypatch.setenv(rs.CACHE_ENV, str(tmp_path / "oracle"))
    rs.clear_memory()
    n = {"tables": 0, "viability": 0}
    build_tables, robust_viability = rs.build_tables, rs.robust_viability

    def tables(*a, **kw):
        n["tables"] += 1
        return build_tables(*a, **kw)

    def viability(*a, **kw):
        n["viability"] += 1
        return robust_viability(*a, **kw)

    monkeypatch.setattr(rs, "build_tables", tables)
    monkeypatch.setattr(rs, "robust_viability", viability)
    yield n
    rs.clear_memory()


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_shield_filter_and_margins_share_one_build(counted):
    calls = []
    table = shield.build_shield(P, TASK, MARGIN, SMALL, progress=lambda d, t: calls.append((d, t)),
                                safe_set="robust")
    s = sets.dp_safe_set(P, TASK.replace(mode="eval"), SMALL)
    tables = rs.eval_tables(P, TASK, SMALL)
    assert counted == {"tables": 1, "viability": 1}
    assert calls and calls[-1][0] == calls[-1][1] == tables.grid.size  # the progress of the one build
    t2, v = rs.robust_set(P, TASK, SMALL)
    assert t2 is tables and counted == {"tables": 1, "viability": 1}
    assert s.T_max.shape == v.ca.shape and table.a_max.shape == (2, tables.grid.size)
    assert shield.is_cached(P, TASK, MARGIN, SMALL, safe_set="robust")
    assert not shield.is_cached(P, TASK, 2.0, SMALL, safe_set="robust")


def test_disk_cache_round_trips_bit_identically(counted, tmp_path):
    v = rs.viability(P, TASK, SMALL)
    table = shield.build_shield(P, TASK, MARGIN, SMALL, safe_set="robust")
    files = sorted(p.name for p in (tmp_path / "oracle").iterdir())
    assert len(files) == 2 and files[0].startswith("shield-") and files[1].startswith("viability-")
    rs.clear_memory()
    assert shield.is_cached(P, TASK, MARGIN, SMALL, safe_set="robust")  # on disk
    v2 = rs.viability(P, TASK, SMALL)
    table2 = shield.build_shield(P, TASK, MARGIN, SMALL, safe_set="robust")
    assert counted == {"tables": 1, "viability": 1}  # nothing built again: no tables needed either
    for f in ("w0", "w1", "ca", "T_max", "T_max_after"):
        assert _same(getattr(v, f), getattr(v2, f)), f
    assert (v.iterations, v.converged) == (v2.iterations, v2.converged)
    for f in ("ca", "T", "a_max", "safe_any"):
        assert _same(getattr(table, f), getattr(table2, f)), f
    assert (table.not_interval, table.margin, table.level_step) == (table2.not_interval, table2.margin,
                                                                    table2.level_step)


def test_a_damaged_cache_file_is_rebuilt_with_a_warning(counted, tmp_path, capsys):
    v = rs.viability(P, TASK, SMALL)
    (path,) = (tmp_path / "oracle").iterdir()
    data = path.read_bytes()
    for i, damage in enumerate(["garbage", "truncated", "other key"], start=2):
        if damage == "garbage":
            path.write_bytes(b"not an npz")
        elif damage == "truncated":
            path.write_bytes(data[: len(data) // 2])
        else:  # a valid file of another key under this name
            other = rs.cache_key("viability", P, TASK.replace(disturbance_magnitude=15.0), SMALL)
            rs._write(path, other, rs._viability_arrays(v))
        rs._SMALL.clear()  # forget the set, keep the tables in memory: only the set's file is damaged
        v2 = rs.viability(P, TASK, SMALL)
        assert counted == {"tables": 1, "viability": i} and _same(v.w0, v2.w0), damage
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "unreadable" in err[0] and str(path) in err[0], damage
        rs._SMALL.clear()
        rs.viability(P, TASK, SMALL)  # the rebuilt file is good again
        assert counted["viability"] == i and capsys.readouterr().err == "", damage


def test_the_key_follows_the_task_model_grid_and_source(monkeypatch):
    key = rs.cache_key("viability", P, TASK, SMALL)
    assert rs.cache_key("viability", P, TASK.replace(mode="eval"), SMALL) == key  # the eval-mode set of both
    assert rs.cache_key("viability", P, TASK.replace(disturbance_magnitude=15.0), SMALL) != key
    assert rs.cache_key("viability", P, TASK.replace(hard_limit=401.0), SMALL) != key
    assert rs.cache_key("viability", CSTRParams(UA=4.5e4), TASK, SMALL) != key
    assert rs.cache_key("viability", P, TASK, Resolution(n_ca=11, dT=4.0, dT_hot=10.0, n_actions=11)) != key
    assert rs.cache_key("shield", P, TASK, SMALL, margin=1.0) != rs.cache_key("shield", P, TASK, SMALL, margin=2.0)
    monkeypatch.setattr(rs, "source_hash", lambda: "0" * 64)  # a change of the oracle's (or model's) code
    assert rs.cache_key("viability", P, TASK, SMALL) != key


def test_the_source_hash_covers_the_modules_that_compute_the_set():
    from pathlib import Path

    root = Path(rs.__file__).resolve().parent.parent
    files = {p.relative_to(root).as_posix() for pkg in rs.SOURCE_PACKAGES for p in (root / pkg).rglob("*.py")}
    assert {"oracle/tables.py", "oracle/viability.py", "oracle/grid.py", "oracle/dp.py",
            "task/core.py", "model/integrators_jax.py"} <= files
    assert "safety/shield.py" in rs.SOURCE_FILES  # the shield's table is cached by the oracle's disk cache
    assert all((root / f).is_file() for f in rs.SOURCE_FILES)


def test_cache_off_writes_nothing(counted, monkeypatch, tmp_path):
    monkeypatch.setenv(rs.CACHE_ENV, "0")
    assert rs.cache_dir() is None
    rs.viability(P, TASK, SMALL)
    assert not (tmp_path / "oracle").exists()
    with pytest.raises(ValueError, match="resolution"):
        rs.viability(P, TASK, (11, 4.0))
