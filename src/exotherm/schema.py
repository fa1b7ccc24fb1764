"""Config keys as dataclass fields with their checks: the validators of the run config and the specs.

    class Section:                       # a frozen dataclass, one field per key
        lr: float = key(POS)             # required, a finite number > 0
        mode: str = key(choice(("a", "b")), "a", extension="a")   # optional, default "a"

:func:`check_section` checks a mapping against a schema (key name -> check, or a nested
schema) and raises :class:`ValueError` naming the dotted key and the valid choices
(``"algo_cfgs.clip must be a finite number >= 0.0, got -1"``,
``"unknown key algo_cfgs.clipp; valid keys of algo_cfgs: [...]"``); :func:`build` makes the
section dataclasses of the checked values; :func:`check_fields` checks a section of a spec
(sweep, robustness, reproduce preset) against the keyed fields of its dataclass.  An int is
accepted where a float is expected and an integral float (``6e6``) where an int is expected.
Standard library only.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Any

Check = Callable[[Any], Any]


class Invalid(Exception):
    """A value failed its check; the message completes ``<dotted key> ...``."""


def is_number(v: Any) -> bool:
    """Whether ``v`` is an int or float (bools are not numbers here)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def number(lo: float | None = None, hi: float | None = None, lo_open: bool = False,
           hi_open: bool = False, optional: bool = False) -> Check:
    """A finite number in [lo, hi] (open ends where asked), returned as float; None too if ``optional``."""
    def desc() -> str:
        parts = []
        if lo is not None:
            parts.append(f"{'>' if lo_open else '>='} {lo}")
        if hi is not None:
            parts.append(f"{'<' if hi_open else '<='} {hi}")
        s = "a finite number" + (" " + " and ".join(parts) if parts else "")
        return s + (" or null" if optional else "")

    def check(v: Any) -> Any:
        if v is None and optional:
            return None
        if not is_number(v) or not math.isfinite(v):
            raise Invalid(f"must be {desc()}")
        v = float(v)
        if lo is not None and (v <= lo if lo_open else v < lo):
            raise Invalid(f"must be {desc()}")
        if hi is not None and (v >= hi if hi_open else v > hi):
            raise Invalid(f"must be {desc()}")
        return v

    return check


def integer(lo: int | None = None, hi: int | None = None, optional: bool = False) -> Check:
    """An integer in [lo, hi] (an integral float is accepted and returned as int); None too if ``optional``."""
    if lo is not None and hi is not None:
        desc = f"an integer in {lo}..{hi}"
    else:
        desc = "an integer" + (f" >= {lo}" if lo is not None else "") + (f" <= {hi}" if hi is not None else "")
    desc += " or null" if optional else ""

    def check(v: Any) -> Any:
        if v is None and optional:
            return None
        if isinstance(v, float) and math.isfinite(v) and v.is_integer():
            v = int(v)
        if not isinstance(v, int) or isinstance(v, bool) or (lo is not None and v < lo) or (hi is not None and v > hi):
            raise Invalid(f"must be {desc}")
        return v

    return check


def boolean(v: Any) -> Any:
    """A bool (YAML's true/false)."""
    if not isinstance(v, bool):
        raise Invalid("must be a bool (true/false)")
    return v


def choice(options: tuple[str, ...], optional: bool = False) -> Check:
    """One of ``options`` (None too if ``optional``)."""
    def check(v: Any) -> Any:
        if v is None and optional:
            return None
        if not isinstance(v, str) or v not in options:
            raise Invalid(f"must be one of {list(options)}" + (" or null" if optional else ""))
        return v

    return check


def text(v: Any) -> Any:
    """A non-empty string."""
    if not isinstance(v, str) or not v:
        raise Invalid("must be a non-empty string")
    return v


def null(why: str) -> Check:
    """Only None (a key kept for a file format's sake; ``why`` says why it must be null)."""
    def check(v: Any) -> Any:
        if v is not None:
            raise Invalid(f"must be null ({why})")
        return None

    return check


def int_list(lo: int, distinct: bool = False) -> Check:
    """A non-empty list of integers >= ``lo``, returned as a tuple (repeats refused if ``distinct``)."""
    def check(v: Any) -> Any:
        if not isinstance(v, (list, tuple)) or not v:
            raise Invalid(f"must be a non-empty list of integers >= {lo}")
        out = []
        for x in v:
            if isinstance(x, float) and x.is_integer():
                x = int(x)
            if not isinstance(x, int) or isinstance(x, bool) or x < lo:
                raise Invalid(f"must be a non-empty list of integers >= {lo}")
            out.append(x)
        if distinct and len(set(out)) != len(out):
            raise Invalid("must not repeat a value")
        return tuple(out)

    return check


def positive_pair(v: Any) -> Any:
    """A pair [start, end] of finite numbers > 0, returned as a tuple of floats."""
    if (not isinstance(v, (list, tuple)) or len(v) != 2
            or not all(is_number(x) and math.isfinite(x) and x > 0 for x in v)):
        raise Invalid("must be a pair [start, end] of numbers > 0")
    return (float(v[0]), float(v[1]))


def names(what: str) -> Check:
    """A list of distinct non-empty strings (``what`` says what they name), returned as a tuple; [] or None: ()."""
    def check(v: Any) -> Any:
        if v is None:
            return ()
        if not isinstance(v, (list, tuple)) or not all(isinstance(a, str) and a for a in v):
            raise Invalid(f"must be a list of {what}")
        if len(set(v)) != len(v):
            raise Invalid("must not repeat a name")
        return tuple(v)

    return check


PROB = number(0.0, 1.0)
POS = number(0.0, lo_open=True)
NONNEG = number(0.0)


def key(check: Check, default: Any = dataclasses.MISSING, *, only: tuple[str, ...] | None = None,
        if_missing: Any = dataclasses.MISSING, extension: Any = dataclasses.MISSING) -> Any:
    """A config key: a dataclass field with its check next to it.

    ``only``: the groups of algorithms that have the key (None: every one with the section; see
    :func:`keys_of`).  ``if_missing``: the value of a key a file may leave out (default: the key
    is required).  ``extension``: one of exotherm's additions to OmniSafe's keys, optional with
    this value as the default (OmniSafe's behaviour) and left out of a written config while it
    holds it.
    """
    if extension is not dataclasses.MISSING:
        if_missing = extension
    meta = {"check": check, "only": only, "if_missing": if_missing, "extension": extension}
    return dataclasses.field(default=default, metadata=meta)


def section(cls: type) -> Any:
    """A nested section (a dataclass of keys), required."""
    return dataclasses.field(metadata={"section": cls})


def keys_of(cls: type, groups: frozenset[str]) -> dict[str, Any]:
    """The keys of section ``cls`` that an owner of key ``groups`` has: name -> check or subsection."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if "section" in f.metadata:
            out[f.name] = keys_of(f.metadata["section"], groups)
        elif f.metadata["only"] is None or groups & set(f.metadata["only"]):
            out[f.name] = f.metadata["check"]
    return out


def field_meta(cls: type, prefix: tuple[str, ...]) -> dict[tuple[str, ...], Any]:
    """dotted path -> field metadata of every key below section ``cls``."""
    out: dict[tuple[str, ...], Any] = {}
    for f in dataclasses.fields(cls):
        if "section" in f.metadata:
            out.update(field_meta(f.metadata["section"], (*prefix, f.name)))
        else:
            out[(*prefix, f.name)] = f.metadata
    return out


def check_section(data: Any, schema: Mapping[str, Any], prefix: str,
                  optional: Mapping[tuple[str, ...], Any]) -> dict[str, Any]:
    """The checked values of mapping ``data`` under ``schema`` (``optional``: path -> value if left out)."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{prefix} must be a mapping, got {data!r}")
    for name in data:
        if name not in schema:
            if not prefix:
                raise ValueError(f"unknown key {name}; valid keys: {sorted(schema)}")
            raise ValueError(f"unknown key {prefix}.{name}; valid keys of {prefix}: {sorted(schema)}")
    out: dict[str, Any] = {}
    for name, check in schema.items():
        dotted = f"{prefix}.{name}" if prefix else name
        path = tuple(dotted.split("."))
        if name not in data:
            if path in optional:
                out[name] = optional[path]
                continue
            raise ValueError(f"missing key {dotted}")
        if isinstance(check, Mapping):
            out[name] = check_section(data[name], check, dotted, optional)
            continue
        out[name] = check_value(check, data[name], dotted)
    return out


def check_value(check: Check, value: Any, dotted: str) -> Any:
    """``check(value)``, or a one-line ``ValueError``: ``"<dotted> must be ..., got <value>"``."""
    try:
        return check(value)
    except Invalid as e:
        raise ValueError(f"{dotted} {e}, got {value!r}") from None


def check_fields(cls: type, data: Any, prefix: str, names: tuple[str, ...]) -> dict[str, Any]:
    """Mapping ``data`` checked against the fields ``names`` of dataclass ``cls`` (declared with :func:`key`).

    A key not in ``names`` is refused with the valid ones; a missing key takes the field's default.
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}
    path = tuple(prefix.split(".")) if prefix else ()
    optional = {(*path, n): fields[n].default for n in names if fields[n].default is not dataclasses.MISSING}
    return check_section(data, {n: fields[n].metadata["check"] for n in names}, prefix, optional)


def build(cls: type, checked: Mapping[str, Any]) -> Any:
    """The section dataclass ``cls`` of checked values (nested sections built too)."""
    nested = {f.name: f.metadata["section"] for f in dataclasses.fields(cls) if "section" in f.metadata}
    return cls(**{k: build(nested[k], v) if k in nested else v for k, v in checked.items()})


def plain(v: Any) -> Any:
    """Tuples (of a frozen config) as lists, for YAML and JSON."""
    if isinstance(v, tuple):
        return [plain(x) for x in v]
    return v
