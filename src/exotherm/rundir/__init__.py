"""The run-folder format, in one place: file names, reading a run, the policy file, atomic writes.

Layout of one training run, ``<out>/<algo>/seed-<seed>/`` (:mod:`exotherm.rundir.layout`)::

    config.yaml      the resolved config of this run (its own ``seed``)
    meta.json        algorithm, seed, the job's seeds, package versions, git revision, command
    progress.csv     one row per finished epoch, OmniSafe's column names (marks a run folder)
    checkpoints/     epoch-<N>.npz: the full training state after N epochs (last two kept)
    policy.npz       actor + observation normaliser of the latest checkpoint (policy_file)
    tb/              TensorBoard event file (logger_cfgs.use_tensorboard), mirrors progress.csv
    done.json        written last: the run is finished and is not trained again
    eval/            episodes.parquet, trajectories.parquet, meta.json (exotherm evaluate)

Every module here imports only the standard library and NumPy at module level (YAML and JAX
inside the functions that need them), so that ``exotherm.load_policy`` also works in the
light Python 3.10 environments.  Nothing outside this package spells a run file's name.
"""
