"""The run config of every command: one language for YAML files, ``--set`` and the library.

:mod:`~exotherm.runconfig.config` (the :class:`Config` of a run: loading, validation, YAML),
:mod:`~exotherm.runconfig.sections` (the training, logger, shield and env sections; the
algorithms' own are :mod:`exotherm.algos.config`'s) and :mod:`~exotherm.runconfig.overrides`
(the one ``--set KEY=VALUE`` grammar).
"""

from exotherm.runconfig.config import (
    EXTENSIONS,
    RL_ALGORITHMS,
    SECTIONS,
    Config,
    apply_sets,
    config_dir,
    cost_limit_in,
    cost_limit_key,
    dump_yaml,
    from_dict,
    load_config,
    override_keys,
    resolve_alias,
    to_dict,
)
from exotherm.runconfig.overrides import COST_LIMIT_ALIAS, env_sets, expand, parse_sets, parse_value
from exotherm.runconfig.sections import DEFAULT_COST_LIMIT, EnvCfgs, LoggerCfgs, ShieldCfgs, TrainCfgs

__all__ = [
    "RL_ALGORITHMS", "COST_LIMIT_ALIAS", "DEFAULT_COST_LIMIT", "EXTENSIONS", "SECTIONS", "Config", "EnvCfgs",
    "LoggerCfgs", "ShieldCfgs", "TrainCfgs", "apply_sets", "config_dir", "cost_limit_in", "cost_limit_key",
    "dump_yaml", "env_sets", "expand", "from_dict", "load_config", "override_keys", "parse_sets", "parse_value",
    "resolve_alias", "to_dict",
]
