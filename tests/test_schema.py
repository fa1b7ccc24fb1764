"""exotherm.schema: the checks every config and spec uses, by hand-worked cases."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from exotherm import schema


@pytest.mark.parametrize("check, value, out", [
    (schema.integer(1), 6e6, 6_000_000),  # an integral float is an int
    (schema.integer(0, 19), 19, 19),
    (schema.integer(1, optional=True), None, None),
    (schema.names("rows"), ["PI", "NMPC"], ("PI", "NMPC")),
    (schema.names("rows"), None, ()),
])
def test_checks_accept_and_normalise(check, value, out):
    got = check(value)
    assert got == out and type(got) is type(out)


@pytest.mark.parametrize("check, value, msg", [
    (schema.integer(1), 0, "x must be an integer >= 1, got 0"),
    (schema.integer(1), True, "x must be an integer >= 1, got True"),
    (schema.integer(0, 19), 25, "x must be an integer in 0..19, got 25"),
    (schema.integer(1, optional=True), 1.5, "x must be an integer >= 1 or null, got 1.5"),
    (schema.names("rows"), "PI", "x must be a list of rows, got 'PI'"),
    (schema.names("rows"), ["PI", ""], "x must be a list of rows, got ['PI', '']"),
    (schema.names("rows"), ["PI", "PI"], "x must not repeat a name, got ['PI', 'PI']"),
])
def test_check_value_is_one_line_naming_the_key(check, value, msg):
    with pytest.raises(ValueError) as e:
        schema.check_value(check, value, "x")
    assert str(e.value) == msg


@dataclass(frozen=True)
class _Spec:
    n: int = schema.key(schema.integer(1), 3)
    mode: str = schema.key(schema.choice(("a", "b")), "a")
    free: str = "not a key"


def test_check_fields_defaults_unknown_keys_and_prefix():
    assert schema.check_fields(_Spec, {"n": 5.0}, "", ("n", "mode")) == {"n": 5, "mode": "a"}
    assert schema.check_fields(_Spec, {}, "sec.sub", ("n",)) == {"n": 3}  # default, unchecked
    with pytest.raises(ValueError, match=r"^unknown key free; valid keys: \['mode', 'n'\]$"):
        schema.check_fields(_Spec, {"free": 1}, "", ("n", "mode"))
    with pytest.raises(ValueError, match=r"^unknown key sec.nn; valid keys of sec: \['n'\]$"):
        schema.check_fields(_Spec, {"nn": 1}, "sec", ("n",))
    with pytest.raises(ValueError, match=r"^sec.mode must be one of \['a', 'b'\], got 'c'$"):
        schema.check_fields(_Spec, {"mode": "c"}, "sec", ("mode",))
