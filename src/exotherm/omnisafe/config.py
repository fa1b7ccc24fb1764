"""exotherm's training config -> OmniSafe 0.5.0's ``custom_cfgs``.

exotherm's YAML already uses OmniSafe's section and key names, with each algorithm's own
keys (``cost_limit`` in ``lagrange_cfgs`` for PPOLag/FOCOPS/CPPOPID but in ``algo_cfgs`` for
PCPO/CPO/P3O; no ``clip`` for PCPO/CPO), so the translation is mostly a copy.  What differs:

* dropped: exotherm-only keys (``train_cfgs.seeds``, ``env_cfgs``: the environment is
  configured through :func:`exotherm.omnisafe.env.set_default_env`, because only PPOLag's
  OmniSafe config has an ``env_cfgs`` key), ``algo`` (OmniSafe takes it as an argument) and
  keys whose value is null (``algo_cfgs.fvp_obs``, ``model_cfgs.actor.lr`` of PCPO/CPO,
  ``lagrange_cfgs.lagrangian_upper_bound``: OmniSafe's defaults are null too, and OmniSafe's
  key check stops at the first null value of a section);
* added: ``train_cfgs.torch_threads`` (OmniSafe's default is 16; set explicitly, 1 by
  default), ``train_cfgs.parallel = 1``, ``logger_cfgs.use_wandb = False`` and
  ``logger_cfgs.log_dir`` (each run gets its own, inside its run folder);
* mapped: ``train_cfgs.device`` ``cpu`` -> ``cpu``, ``gpu`` -> ``cuda:0``, ``auto`` -> ``cuda:0``
  if torch sees a GPU, else ``cpu``.

OmniSafe rejects a key that its config for the algorithm does not have
(``KeyError: 'Invalid key: ...'``); :func:`check_against_omnisafe` runs that check up front
and names the dotted key.  This module imports neither torch nor OmniSafe at import time.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

#: keys of exotherm's config that OmniSafe does not have (dotted), dropped by the translation
EXOTHERM_ONLY = ("algo", "train_cfgs.seeds", "env_cfgs")


def _device(name: str) -> str:
    if name == "cpu":
        return "cpu"
    if name == "gpu":
        return "cuda:0"
    if name == "auto":
        import torch

        return "cuda:0" if torch.cuda.is_available() else "cpu"
    raise ValueError(f"train_cfgs.device must be cpu, gpu or auto, got {name!r}")


def _drop_none(d: Any) -> Any:
    if isinstance(d, Mapping):
        return {k: _drop_none(v) for k, v in d.items() if v is not None}
    if isinstance(d, tuple):
        return [_drop_none(x) for x in d]
    if isinstance(d, list):
        return [_drop_none(x) for x in d]
    return d


def to_omnisafe(cfg: Mapping[str, Any], log_dir: str, torch_threads: int = 1) -> dict[str, Any]:
    """OmniSafe ``custom_cfgs`` from an exotherm config as plain data (``exotherm.runconfig.to_dict``)."""
    if not isinstance(torch_threads, int) or isinstance(torch_threads, bool) or torch_threads < 1:
        raise ValueError(f"torch_threads must be an integer >= 1, got {torch_threads!r}")
    data = copy.deepcopy(dict(cfg))
    data.pop("algo", None)
    data.pop("env_cfgs", None)
    train = dict(data.get("train_cfgs", {}))
    train.pop("seeds", None)
    if "device" in train:
        train["device"] = _device(train["device"])
    train["torch_threads"] = int(torch_threads)
    train["parallel"] = 1
    data["train_cfgs"] = train
    logger = dict(data.get("logger_cfgs", {}))
    logger["log_dir"] = str(log_dir)
    logger["use_wandb"] = False
    data["logger_cfgs"] = logger
    return _drop_none(data)


def omnisafe_defaults(algo: str) -> dict[str, Any]:
    """OmniSafe 0.5.0's default config of an on-policy ``algo`` (its ``configs/on-policy/<algo>.yaml``)."""
    from omnisafe.utils.config import get_default_kwargs_yaml

    return get_default_kwargs_yaml(algo, "", "on-policy").todict()


def _check(custom: Mapping[str, Any], default: Mapping[str, Any], prefix: str) -> None:
    for key, value in custom.items():
        dotted = f"{prefix}.{key}" if prefix else key
        if key not in default:
            raise ValueError(f"OmniSafe's config has no key {dotted}; valid keys of {prefix or 'the config'}: "
                             f"{sorted(default)}")
        if isinstance(value, Mapping) and key != "env_cfgs":
            if not isinstance(default[key], Mapping):
                raise ValueError(f"{dotted} is not a section in OmniSafe's config")
            _check(value, default[key], dotted)


def check_against_omnisafe(algo: str, custom: Mapping[str, Any]) -> None:
    """Raise ValueError naming the first key of ``custom`` that OmniSafe's ``algo`` config lacks."""
    _check(custom, omnisafe_defaults(algo), "")


def missing_keys(algo: str, custom: Mapping[str, Any]) -> list[str]:
    """OmniSafe keys of ``algo`` that ``custom`` leaves at OmniSafe's default (dotted, sorted)."""
    out: list[str] = []

    def walk(default: Mapping[str, Any], mine: Mapping[str, Any], prefix: str) -> None:
        for key, value in default.items():
            dotted = f"{prefix}.{key}" if prefix else key
            if key not in mine:
                out.append(dotted)
            elif isinstance(value, Mapping) and isinstance(mine[key], Mapping):
                walk(value, mine[key], dotted)

    walk(omnisafe_defaults(algo), custom, "")
    return sorted(out)
