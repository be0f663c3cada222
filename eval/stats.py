"""Small statistics for the evaluation: Wilson score intervals for success rates, summaries."""

from __future__ import annotations

import math
from collections.abc import Sequence


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (95 % for z = 1.96).

    centre = (p + z^2 / 2n) / (1 + z^2 / n),  half = z sqrt(p (1 - p) / n + z^2 / 4n^2) / (1 + z^2 / n).
    n = 0 carries no information: (0, 1)."""
    if n < 0 or k < 0 or k > n:
        raise ValueError(f"wilson: need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if k == 0 else max(0.0, centre - half)  # exact at the edges (round-off would leave 1e-17)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


def rate(k: int, n: int) -> dict:
    """{'episodes', 'successes', 'success_rate', 'ci95'}; the rate is None when n = 0."""
    lo, hi = wilson(k, n)
    return {"episodes": n, "successes": k, "success_rate": (k / n) if n else None, "ci95": [lo, hi]}


def describe(values: Sequence[float]) -> dict | None:
    """mean / median / p95 / min / max of a sample (None for an empty one)."""
    v = sorted(float(x) for x in values)
    if not v:
        return None
    n = len(v)

    def q(f: float) -> float:  # linear interpolation between order statistics
        pos = f * (n - 1)
        i = int(math.floor(pos))
        j = min(i + 1, n - 1)
        return v[i] + (v[j] - v[i]) * (pos - i)

    return {"n": n, "mean": sum(v) / n, "median": q(0.5), "p95": q(0.95), "min": v[0], "max": v[-1]}
