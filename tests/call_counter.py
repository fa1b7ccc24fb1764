"""A test helper: a function wrapped so that a test can count its calls (what a rerun recomputes)."""

from __future__ import annotations


class Counter:
    """Wraps a function and counts its calls."""

    def __init__(self, fn):
        self.fn, self.calls = fn, 0

    def __call__(self, *a, **k):
        self.calls += 1
        return self.fn(*a, **k)
