"""Sweeps on Ray: algorithms x seeds x config overrides x env variants, fault-tolerant and resumable.

    exotherm sweep SPEC.yaml [--address ADDR] [--out DIR] [--num-cpus N]

    from exotherm.experiments.sweep import load_spec, plan_units, run_grid
    spec = load_spec("sweep.yaml")              # validated; ValueError naming the bad key
    units = plan_units(spec)                    # list[UnitSpec], deterministic
    result = run_grid(units, "runs/sweep")      # local Ray instance (or address="ray://..."/"auto")

A spec (YAML)::

    algorithms: [PPO, PPOLag]         # OmniSafe's spelling, as exotherm train --algo
    seeds: 0-8                        # "0-8", "0,3,5", a list or an int
    seeds_per_unit: 3                 # seeds vmapped in one training job (default: all of them)
    total_steps: 6e6                  # optional: train_cfgs.total_steps
    set:                              # fixed overrides (dotted keys as exotherm train --set)
      algo_cfgs.steps_per_epoch: 5000 # or a value per algorithm: {PPO: 5000, DAgger: 4800}
    grid:                             # swept overrides: key -> non-empty list of values
      cost_limit: [40, 80, 120]       # alias of lagrange_cfgs.cost_limit / algo_cfgs.cost_limit
    env:                              # swept env variants: TaskConfig field (or model.<CSTRParams field>)
      termination_penalty: [0, 100]
    evaluate: true                    # or false, or {episodes: 100, eval_seed: 1234, horizon: 300}
    num_cpus: 1                       # CPUs per unit
    num_gpus: auto                    # per unit: auto = 1 where the cluster has GPUs, else 0
    max_retries: 3                    # retries of a unit whose worker dies
    storage: auto                     # auto | shared | gather (see below)
    compile_cache: true               # JAX's persistent compilation cache on each node
    niceness: null                    # the workers' nice level (null: Ray's default, 15)

The grid is the Cartesian product of ``grid`` and ``env`` for every algorithm.  A key
applies to the algorithms that have it (``lagrange_cfgs.cost_limit`` exists for PPOLag,
FOCOPS and CPPOPID, not for PPO); a key no algorithm of the sweep has is an error.
Grid points that resolve to the same config for an algorithm (PPO under every cost
limit) are one unit, not several.

**Unit of work**: one training job -- one algorithm and resolved config, a chunk of
``seeds_per_unit`` seeds vmapped (:func:`exotherm.experiments.train.train`) -- followed by
its evaluation (:func:`exotherm.experiments.evaluate.evaluate_runs`), as one Ray task
requesting ``num_cpus`` CPUs (and ``num_gpus`` GPUs only if the cluster reports GPUs).

**Layout** (deterministic, never a timestamp)::

    <out>/sweep.json                              the units of the sweeps run into <out>
    <out>/runs/<algo>-<hash>/unit.json            algorithm, overrides, grid labels, resolved config
    <out>/runs/<algo>-<hash>/<algo>/seed-<s>/     exotherm's run folder (exotherm.rundir), eval/ inside
    <out>/runs/<algo>-<hash>/units/seeds-<..>.json  one unit's record: host, attempts, wall time
    <out>/runs/PI-baseline-<hash>/eval/           the PI baseline on one env variant's scenarios
    <out>/variants/<grid point>/                  hard links: every algorithm at that grid point

``<hash>`` is :func:`config_hash`: SHA-256 of the resolved config dict (sorted keys,
numbers as floats) without the seeds, so each ``<algo>-<hash>`` folder is a valid
``exotherm train --out`` root.  ``exotherm report <out>/runs`` reads every run once (an
algorithm's grid points pooled); ``exotherm report <out>/variants/<grid point>``
compares the algorithms at one grid point (``cost_limit=40,termination_penalty=100.0``).
The variant folders exist when the grid has more than one point; do not report ``<out>``
itself then (it holds every run twice).

**Storage**: ``shared`` -- every worker writes under ``<out>`` (a shared filesystem such as
NFS, or the local disk of a one-machine instance).  ``gather`` -- a worker trains in a
node-local scratch folder and returns the unit's files as bytes; the driver writes them
under ``<out>``.  ``auto`` -- shared when the worker sees the token file the driver just
wrote into ``<out>``, else gather.

A relative ``algo_cfgs.oracle`` (DAgger's expert, an ``exotherm oracle`` folder) is a folder below
``<out>``: the config then names no absolute path, and a gathered unit's worker gets the folder's files
from the driver (the unit's ``inputs``) before it trains.

**Fault tolerance**: a unit whose worker dies is retried by Ray (``max_retries``) and
resumes from its last checkpoint (the engine checkpoints every
``logger_cfgs.save_model_freq`` epochs).  A sweep stopped and started again skips every
unit whose runs are finished (``done.json``) and evaluated with the same settings, and
resumes the others from their checkpoints.
"""

from __future__ import annotations

from exotherm.experiments.sweep.plan import (  # noqa: F401
    baseline_jobs,
    config_dict_without_seeds,
    config_hash,
    describe,
    load_spec,
    plan_units,
    variant_name,
    write_manifest,
)
from exotherm.experiments.sweep.ray_driver import (  # noqa: F401
    SCRATCH_ENV,
    Job,
    JobsResult,
    SweepResult,
    input_files,
    run_grid,
    run_jobs,
    scratch_root,
    sweep,
    task_options,
    write_unit_files,
)
from exotherm.experiments.sweep.spec import (  # noqa: F401
    COST_LIMIT_ALIAS,
    EVAL_KEYS,
    MANIFEST,
    RUNS_DIR,
    SPEC_KEYS,
    STORAGE,
    TOKEN_FILE,
    UNIT_FILE,
    UNITS_DIR,
    SweepSpec,
    parse_spec,
    read_spec_file,
    resolve_key,
    valid_keys,
)
from exotherm.experiments.sweep.unit import (  # noqa: F401
    BaselineSpec,
    FolderJob,
    UnitSpec,
    eval_kwargs,
    evaluate_unit,
    job_finished,
    run_baseline,
    run_unit,
    train_unit,
    unit_finished,
)
from exotherm.experiments.sweep.views import (  # noqa: F401
    VIEWS_DIR,
    write_views,
)
