"""Train one seed with OmniSafe 0.5.0's own algorithm on the CSTR, into an exotherm run folder.

    .venv-omnisafe/bin/python -m exotherm.omnisafe.train --run-dir runs/omnisafe/PCPO/seed-0

Started by ``exotherm train --backend omnisafe`` (one process per seed), which writes the
run folder's resolved ``config.yaml`` first.  This process:

1. validates ``config.yaml`` (:func:`exotherm.runconfig.from_dict`) and translates it to
   OmniSafe's ``custom_cfgs`` (:mod:`exotherm.omnisafe.config`);
2. writes ``meta.json`` (backend, this interpreter's package versions, git revision, the
   OmniSafe config);
3. runs ``omnisafe.Agent(algo, "UnstableCSTR-v0", custom_cfgs).learn()`` with OmniSafe's own
   log folder inside the run folder (``omnisafe/<algo>-{UnstableCSTR-v0}/seed-XXX-<time>/``:
   its progress.csv -- renamed ``progress.omnisafe.csv`` at the end, so that exotherm's tools do
   not take OmniSafe's folder for a run folder --, config.json, torch_save/epoch-N.pt,
   TensorBoard files), so that runs never share a log folder;
4. after every epoch copies OmniSafe's progress.csv (its column names, its values) to the run
   folder's ``progress.csv``; at every OmniSafe model save (``save_model_freq`` epochs and the
   end) exports the actor and the observation normaliser to ``policy.npz`` in the layout of
   :mod:`exotherm.rundir.policy_file` (so ``exotherm.load_policy`` and ``exotherm evaluate`` use it);
5. writes ``done.json`` last.

OmniSafe 0.5.0 cannot resume a run: an unfinished run folder is trained again from scratch.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from exotherm.runconfig import from_dict, to_dict
from exotherm.rundir import atomic, layout
from exotherm.rundir.layout import OMNISAFE_DIR, OMNISAFE_PROGRESS
from exotherm.rundir.policy_file import policy_arrays, write_policy
from exotherm.rundir.versions import OMNISAFE_PACKAGES, package_versions, run_meta

PACKAGES = OMNISAFE_PACKAGES
INT_COLUMNS = ("Train/Epoch", "Train/StopIter", "TotalEnvSteps")


def versions() -> dict[str, str]:
    """Package versions of the OmniSafe side (Python 3.10 venv)."""
    return package_versions(PACKAGES)


def _omnisafe_value(column: str, v: str) -> Any:
    try:
        x: Any = float(v)
    except ValueError:
        return v
    return int(x) if column in INT_COLUMNS and x.is_integer() else x


def read_omnisafe_progress(path: Path) -> tuple[list[str], list[dict[str, Any]]]:
    """Columns and rows of OmniSafe's progress.csv (values as float; counters as int; text kept)."""
    return layout.read_progress(path, parse=_omnisafe_value)


def actor_arrays(actor: Any, obs_normalizer: Any, obs_normalize: bool, activation: str, epoch: int) -> dict:
    """``policy.npz`` arrays (:func:`exotherm.rundir.policy_file.policy_arrays`) from OmniSafe's actor."""
    import torch

    linears = [m for m in actor.mean.modules() if isinstance(m, torch.nn.Linear)]
    layers = [{"w": lin.weight.detach().cpu().numpy().T, "b": lin.bias.detach().cpu().numpy()}  # (out, in) -> (in, out)
              for lin in linears]
    norm: dict[str, Any] = {}
    if obs_normalizer is not None:
        norm = {"obs_mean": obs_normalizer.mean.detach().cpu().numpy(),
                "obs_std": obs_normalizer.std.detach().cpu().numpy(), "obs_count": int(obs_normalizer._count)}
    return policy_arrays(layers, log_std=actor.log_std.detach().cpu().numpy(), obs_normalize=obs_normalize,
                         activation=activation, epoch=epoch, dtype=np.float32, **norm)


def train_run(run: str | Path, torch_threads: int = 1, progress: bool = True) -> Path:
    """Train the run folder ``run`` (holding its ``config.yaml``) with OmniSafe; return it."""
    from exotherm.omnisafe.config import check_against_omnisafe, to_omnisafe

    run = Path(run).resolve()
    cfg_file = run / layout.CONFIG_FILE
    if not cfg_file.exists():
        raise ValueError(f"no config.yaml in {run}: start OmniSafe runs with `exotherm train --backend omnisafe`")
    data = yaml.safe_load(cfg_file.read_text(encoding="utf-8"))
    algo = data.get("algo") if isinstance(data, dict) else None
    cfg = from_dict(str(algo), data)
    plain = to_dict(cfg)
    if layout.is_finished(run):
        return run
    log_root = run / OMNISAFE_DIR
    if log_root.exists():  # an unfinished earlier attempt: OmniSafe cannot resume
        shutil.rmtree(log_root)
    for stale in (layout.PROGRESS_FILE, layout.POLICY_FILE):
        (run / stale).unlink(missing_ok=True)
    custom = to_omnisafe(plain, str(log_root), torch_threads=torch_threads)
    check_against_omnisafe(algo, custom)

    import omnisafe

    from exotherm.omnisafe.env import OMNISAFE_ENV_ID, set_default_env

    set_default_env(task=cfg.env_cfgs.task, params=cfg.env_cfgs.model)
    epochs = cfg.train_cfgs.total_steps // cfg.algo_cfgs.steps_per_epoch
    atomic.atomic_write_json(run / layout.META_FILE, run_meta(algo, cfg.seed, list(cfg.train_cfgs.seeds), {
        "backend": "omnisafe",
        "versions": versions(),
        "total_steps": cfg.train_cfgs.total_steps, "epochs": epochs,
        "steps_per_epoch": cfg.algo_cfgs.steps_per_epoch,
        "torch_threads": int(torch_threads),
        "omnisafe_env_id": OMNISAFE_ENV_ID,
        "omnisafe_custom_cfgs": custom,
    }))

    agent = omnisafe.Agent(algo, OMNISAFE_ENV_ID, custom_cfgs=custom)
    algo_obj = agent.agent
    logger = algo_obj.logger
    omni_dir = Path(logger.log_dir)
    saved = logger._what_to_save  # {'pi': actor, 'obs_normalizer': Normalizer} (OmniSafe's torch_save)
    activation = cfg.model_cfgs.actor.activation
    state = {"t0": time.time(), "cols": [], "rows": []}

    def ingest() -> None:
        cols, rows = read_omnisafe_progress(omni_dir / layout.PROGRESS_FILE)
        state["cols"], state["rows"] = cols, rows
        layout.write_progress(run / layout.PROGRESS_FILE, cols, rows)

    orig_dump, orig_save = logger.dump_tabular, logger.torch_save

    def dump_tabular() -> None:
        orig_dump()
        ingest()
        if progress and state["rows"]:
            row = state["rows"][-1]
            print(f"omnisafe {algo} seed {cfg.seed}: epoch {int(row.get('Train/Epoch', 0)) + 1}/{epochs}, "
                  f"{int(row.get('TotalEnvSteps', 0))} steps, {row.get('Time/FPS', float('nan')):.0f} steps/s, "
                  f"EpRet {row.get('Metrics/EpRet', float('nan')):.1f}, "
                  f"EpCost {row.get('Metrics/EpCost', float('nan')):.1f}", file=sys.stderr, flush=True)

    def torch_save() -> None:
        orig_save()
        epoch = int(logger._epoch)
        if epoch > 0:  # OmniSafe also saves the untrained model before the first epoch
            write_policy(run, actor_arrays(saved["pi"], saved.get("obs_normalizer"),
                                                       cfg.algo_cfgs.obs_normalize, activation, epoch))

    logger.dump_tabular, logger.torch_save = dump_tabular, torch_save
    agent.learn()
    ingest()
    # a folder holding progress.csv is a run folder to exotherm's tools (evaluate, reports):
    # OmniSafe's own copy, inside this run folder, is renamed once OmniSafe has closed it
    (omni_dir / layout.PROGRESS_FILE).replace(omni_dir / OMNISAFE_PROGRESS)
    if (omni_dir / "config.json").exists():
        shutil.copyfile(omni_dir / "config.json", run / layout.OMNISAFE_CONFIG)
    last = state["rows"][-1] if state["rows"] else {}
    atomic.atomic_write_json(run / layout.DONE_FILE, {
        "backend": "omnisafe",
        "epochs": epochs, "total_env_steps": epochs * cfg.algo_cfgs.steps_per_epoch,
        "final": {k: last.get(k) for k in ("Metrics/EpRet", "Metrics/EpCost", "Metrics/EpLen",
                                           "Metrics/LagrangeMultiplier") if k in last},
        "wall_time_s": time.time() - state["t0"],
        "omnisafe_log_dir": str(omni_dir.relative_to(run)),
    })
    return run


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m exotherm.omnisafe.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run-dir", required=True, help="run folder holding the resolved config.yaml")
    p.add_argument("--torch-threads", type=int, default=1, help="torch threads (OmniSafe's torch_threads)")
    p.add_argument("--quiet", action="store_true", help="no per-epoch line on stderr")
    args = p.parse_args(argv)
    try:
        train_run(args.run_dir, torch_threads=args.torch_threads, progress=not args.quiet)
    except ValueError as e:
        print(f"exotherm.omnisafe.train: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
