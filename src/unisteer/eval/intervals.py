"""Confidence intervals for success rates.

Every success figure in a report, a table or a plot carries a 95 % Wilson score interval on the
trials it counts (Wilson, 1927): unlike the normal approximation it stays inside [0, 1] and is
not degenerate at 0 / n or n / n, which is where 20-trial evaluations often land.
"""

from __future__ import annotations

import math

Z95 = 1.959963984540054
"""The two-sided 95 % standard-normal quantile."""


def wilson(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval ``(lo, hi)`` (fractions in [0, 1]) for ``successes`` out of ``n``.

    ``lo, hi = (p + z²/2n ∓ z·sqrt(p(1−p)/n + z²/4n²)) / (1 + z²/n)`` with ``p = successes / n``.
    Raises ``ValueError`` unless ``0 <= successes <= n`` and ``n >= 1`` (integers) and ``z > 0``.
    """
    if int(successes) != successes or int(n) != n:
        raise ValueError(f"successes and n must be integers, got {successes}, {n}")
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"need n >= 1 and 0 <= successes <= n, got {successes}/{n}")
    if not z > 0:
        raise ValueError(f"z must be > 0, got {z}")
    p = successes / n
    z2 = z * z
    centre = p + z2 / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    denom = 1 + z2 / n
    lo, hi = (centre - half) / denom, (centre + half) / denom
    # exact ends at 0 / n and n / n (the formula gives them up to rounding)
    return (0.0 if successes == 0 else max(0.0, lo), 1.0 if successes == n else min(1.0, hi))


def format_interval(successes: int, n: int) -> str:
    """``[12.3, 45.6]``: the 95 % Wilson interval in percent, one decimal."""
    lo, hi = wilson(successes, n)
    return f"[{100 * lo:.1f}, {100 * hi:.1f}]"
