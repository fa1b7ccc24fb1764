"""The reward-cost frontier of the CMDP from Lagrangian DP solutions.

Each lambda >= 0 gives a deterministic policy maximising E[R - lambda C]; its point
(E[C], E[R]) lies on the upper concave hull of every achievable (E[C], E[R]) pair
(policies randomised at the start of an episode included).  Between two neighbouring
hull points the frontier is the straight segment of their mixtures, so the best
reward at a cost limit d is read off the hull by linear interpolation; below the
minimum cost no policy meets the limit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

DEFAULT_LAMBDAS = (0.0, *np.round(np.logspace(-2, 4, 24), 6).tolist())


@dataclass(frozen=True)
class FrontierPoint:
    lam: float | None  # None: the cost objective (the lambda -> infinity end)
    expected_reward: float
    expected_cost: float


def check_lambdas(lambdas: Sequence[float]) -> tuple[float, ...]:
    out = []
    for lam in lambdas:
        if isinstance(lam, bool) or not isinstance(lam, (int, float, np.floating, np.integer)):
            raise ValueError(f"lambda must be a number, got {lam!r}")
        if not np.isfinite(lam) or lam < 0:
            raise ValueError(f"lambda must be finite and >= 0, got {lam!r}")
        out.append(float(lam))
    if not out:
        raise ValueError("give at least one lambda")
    return tuple(sorted(set(out)))


def hull(points: Sequence[FrontierPoint]) -> list[FrontierPoint]:
    """The upper concave hull of (E[C], E[R]), by increasing cost, dominated points removed."""
    pts = sorted(points, key=lambda p: (p.expected_cost, -p.expected_reward))
    keep: list[FrontierPoint] = []
    for p in pts:
        if keep and p.expected_reward <= keep[-1].expected_reward:
            continue  # costs at least as much for no more reward
        while len(keep) >= 2:
            a, b = keep[-2], keep[-1]
            cross = ((b.expected_cost - a.expected_cost) * (p.expected_reward - a.expected_reward)
                     - (b.expected_reward - a.expected_reward) * (p.expected_cost - a.expected_cost))
            if cross >= 0:  # b lies on or below the chord a-p
                keep.pop()
            else:
                break
        keep.append(p)
    return keep


def reward_at(points: Sequence[FrontierPoint], d: float) -> float:
    """The best E[R] of any (randomised) policy with E[C] <= d; -inf below the minimum cost."""
    h = hull(points)
    if d < h[0].expected_cost:
        return float("-inf")
    for a, b in zip(h, h[1:], strict=False):
        if a.expected_cost <= d <= b.expected_cost:
            f = (d - a.expected_cost) / (b.expected_cost - a.expected_cost)
            return a.expected_reward + f * (b.expected_reward - a.expected_reward)
    return h[-1].expected_reward


def cost_at(points: Sequence[FrontierPoint], r: float) -> float:
    """The lowest E[C] of any (randomised) policy with E[R] >= r; +inf above the maximum reward."""
    h = hull(points)
    if r > h[-1].expected_reward:
        return float("inf")
    if r <= h[0].expected_reward:
        return h[0].expected_cost
    for a, b in zip(h, h[1:], strict=False):
        if a.expected_reward <= r <= b.expected_reward:
            f = (r - a.expected_reward) / (b.expected_reward - a.expected_reward)
            return a.expected_cost + f * (b.expected_cost - a.expected_cost)
    return h[-1].expected_cost
