"""Variant labels in words: ``"PPO [reward_normalize_mode=scale, enabled=True]"`` is written
"PPO, scale-only reward normaliser, shielded training" in the report's tables and figures.

A variant label (:func:`exotherm.reports.study.variant_labels`) names the config keys in which the
runs of one algorithm differ; :func:`describe` turns each ``key=value`` into a phrase (:data:`PHRASES`
for the keys a study varies, else "key value" with the underscores as spaces).
"""

from __future__ import annotations

import re
from collections.abc import Callable


def _num(v: str) -> str:
    try:
        return f"{float(v):g}"
    except ValueError:
        return v


def _onoff(on: str, off: str) -> Callable[[str], str]:
    return lambda v: on if v == "True" else off if v == "False" else f"{on} {v}"


_NORMALISER = {"scale": "scale-only", "omnisafe": "OmniSafe's", "none": "no"}

#: Phrases of the config keys (the last part of the dotted key) that studies vary.
PHRASES: dict[str, Callable[[str], str]] = {
    "enabled": _onoff("shielded training", "unshielded training"),  # shield_cfgs.enabled
    "reward_normalize_mode": lambda v: f"{_NORMALISER.get(v, v)} reward normaliser",
    "cost_normalize_mode": lambda v: f"{_NORMALISER.get(v, v)} cost normaliser",
    "reward_normalize": _onoff("reward normalised", "reward not normalised"),
    "cost_normalize": _onoff("cost normalised", "cost not normalised"),
    "obs_normalize": _onoff("observations normalised", "observations not normalised"),
    "cost_limit": lambda v: f"cost limit {_num(v)}",
    "termination_penalty": lambda v: f"termination penalty {_num(v)}",
    "termination_cost_rate": lambda v: f"termination cost rate {_num(v)}",
    "observe_time": _onoff("observes the time", "blind to the time"),
    "observe_previous_action": _onoff("observes a_{t-1}", "blind to a_{t-1}"),
    "margin": lambda v: f"shield margin {_num(v)} K",
    "noise_sigmas": lambda v: f"shield noise {_num(v)} sigma",
    "safe_set": lambda v: f"{v} safe set",
    "total_steps": lambda v: f"{_num(v)} steps",
}

_ITEM = re.compile(r",\s*(?=[A-Za-z_][\w.]*=)")


def phrase(item: str) -> str:
    """One ``key=value`` in words."""
    key, _, value = item.partition("=")
    words = PHRASES.get(key)
    return words(value) if words is not None else f"{key.replace('_', ' ')} {_num(value)}"


def describe(variant: str) -> str:
    """``" [k=v, k2=v2]"`` (a variant label's tail) -> ``", phrase, phrase2"``; other text unchanged."""
    m = re.fullmatch(r"\s*\[(.*)\]\s*", variant)
    if m is None:
        return variant
    return "".join(", " + phrase(item) for item in _ITEM.split(m.group(1)) if item)
