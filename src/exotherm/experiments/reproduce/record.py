"""``OUT/reproduce.json`` of ``exotherm reproduce``: the resolved preset, the units, and the wall and CPU
seconds of every stage over every invocation (rewritten atomically after every stage)."""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from exotherm.experiments.reproduce.presets import Preset, preset_dict
from exotherm.rundir import atomic
from exotherm.rundir.layout import REPRODUCE_FILE


def cpu_s() -> float:
    """CPU seconds of this process and its finished children (user + system)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def now() -> str:
    """The UTC time as ``2026-12-21T18:00:00Z``."""
    return _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def fmt_s(s: float) -> str:
    """Seconds as ``12m05s`` or ``1h02m05s``."""
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m{s % 60:02d}s" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def _versions(ray: bool) -> dict[str, str]:
    from exotherm.rundir.versions import study_versions  # lazy: keeps importlib.metadata out of `exotherm --help`

    return study_versions(ray)


class Record:
    """``OUT/reproduce.json``: rewritten atomically after every stage (and on an interruption)."""

    def __init__(self, out: Path, preset: Preset, units: Sequence[Any], ident: dict, mode: str,
                 address: str | None, old: dict | None):
        from exotherm.rundir import versions  # lazy: keeps importlib.metadata out of `exotherm --help`

        self.path = out / REPRODUCE_FILE
        self.data: dict[str, Any] = {
            "preset": preset_dict(preset),
            "identity": ident,
            "units": [{"unit": u.uid, "algo": u.algo, "seeds": list(u.seeds), "config_hash": u.config_hash,
                       "dir": u.dirname, "epochs": u.epochs, "overrides": dict(u.overrides)} for u in units],
            "versions": _versions(mode == "ray"),
            "git": versions.git_revision(),
            **versions.machine(),
            "cpus": os.cpu_count(),
            "status": "running",
            "stages": {},  # stage -> wall seconds summed over every invocation
            "invocations": list((old or {}).get("invocations", [])),
        }
        self.inv: dict[str, Any] = {"started": now(), "finished": None, "mode": mode, "address": address,
                                    "command": list(sys.argv), "status": "running", "stages": {}, "cpu_s": {},
                                    "load_average_at_start": list(os.getloadavg()) if hasattr(os, "getloadavg")
                                    else None,
                                    "train_s": {}, "evaluate_s": {}, "oracle_s": {}, "trained": [],
                                    "skipped_training": [],
                                    "evaluated": [], "skipped_evaluation": []}
        self.data["invocations"].append(self.inv)
        self.write()

    @contextlib.contextmanager
    def timed(self, stage: str, per: str | None = None, key: str | None = None) -> Iterator[None]:
        """Add the wall (and this process's CPU) time of the block to ``stage`` (and ``per[key]``)."""
        w, c = time.time(), cpu_s()
        try:
            yield
        finally:
            dw, dc = time.time() - w, cpu_s() - c
            st = self.inv["stages"]
            st[stage] = st.get(stage, 0.0) + dw
            self.inv["cpu_s"][stage] = self.inv["cpu_s"].get(stage, 0.0) + dc
            if per is not None:
                self.inv[per][key] = self.inv[per].get(key, 0.0) + dw
            self.write()

    def write(self) -> None:
        self.data["stages"] = self._sum("stages")
        self.data["cpu_s"] = self._sum("cpu_s")
        self.data["per_algorithm_s"] = {"train": self._sum("train_s"), "evaluate": self._sum("evaluate_s")}
        atomic.atomic_write_json(self.path, self.data)

    def _sum(self, key: str) -> dict[str, float]:
        """``invocation[key]`` (a name -> seconds dict) summed over every invocation."""
        totals: dict[str, float] = {}
        for inv in self.data["invocations"]:
            for k, v in (inv.get(key) or {}).items():
                totals[k] = totals.get(k, 0.0) + float(v)
        return totals

    def finish(self, status: str) -> None:
        self.inv["status"] = status
        self.inv["finished"] = now()
        self.data["status"] = status
        self.write()

    def report_rows(self) -> list[tuple[str, float | None, str]]:
        """(stage, wall s, note) rows for the report: totals over invocations and this one."""
        n = len(self.data["invocations"])
        totals = self._sum("stages")
        p = self.data["preset"]
        rows: list[tuple[str, float | None, str]] = [(
            f"preset {p['name']}", None, f"{len(p['algorithms'])} algorithm(s) x {len(p['seeds'])} seed(s) x "
            f"{p['total_steps']:,} env steps, {p['steps_per_epoch'] or 'config'} steps per epoch, {p['episodes']} "
            f"evaluation episodes per seed; OUT/{REPRODUCE_FILE} holds the resolved preset")]
        for k, v in totals.items():
            rows.append((k, v, f"summed over {n} invocation(s) of exotherm reproduce; this one: "
                               f"{self.inv['stages'].get(k, 0.0):.1f} s wall, "
                               f"{self.inv['cpu_s'].get(k, 0.0):.1f} s CPU of the driver process"))
        for algo, s in self._sum("train_s").items():
            rows.append((f"train {algo}", s, "the engine's job for all seeds (vmapped), compilation included"))
        for algo, s in self._sum("evaluate_s").items():
            rows.append((f"evaluate {algo}", s, "all seeds x episodes, compilation included"))
        return rows
