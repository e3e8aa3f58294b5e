"""Small statistics for Monte Carlo campaigns: success rates with confidence intervals.

The Wilson score interval is used rather than the normal ("Wald") approximation because
campaigns are often small and success rates near 0 or 1, where Wald intervals collapse
to zero width or leave [0, 1].
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion.

    Args:
        k: number of successes (0 <= k <= n).
        n: number of trials.
        z: standard-normal quantile of the two-sided level (1.96 for 95 %).

    Returns:
        (low, high), both within [0, 1]; (0.0, 1.0) when ``n == 0`` (no information).
    """
    if n < 0 or k < 0 or k > n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return 0.0, 1.0
    p = k / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def success_table(records: Iterable[dict], selectors: Iterable[str | None]) -> list[dict]:
    """One row per selector: runs, successes, rate, 95 % Wilson interval, failure counts.

    Args:
        records: campaign records (each with ``selector``, ``success``, ``failure_modes``).
        selectors: the selectors to report, in order.

    Returns:
        Rows ``{selector, n, successes, rate, low, high, truly_safe, safe_low, safe_high,
        failure_counts}``; ``rate`` is None for a selector without records.
        ``truly_safe`` counts the runs whose selected site is safe in the terrain's truth
        (the summary's ``site.truly_safe``: a whole VFDE within the slope and hazard
        tolerances, stricter than a landing, which needs only the lander's footprint),
        with its own 95 % Wilson interval; a run without a summary counts as not safe.
        ``failure_counts`` maps each failure mode to the number of runs that had it (a run
        can have several).
    """
    records = list(records)
    rows = []
    for selector in selectors:
        mine = [r for r in records if r.get("selector") == selector]
        n = len(mine)
        k = sum(1 for r in mine if r.get("success"))
        low, high = wilson_interval(k, n)
        safe = sum(
            1 for r in mine if ((r.get("summary") or {}).get("site") or {}).get("truly_safe")
        )
        safe_low, safe_high = wilson_interval(safe, n)
        counts = Counter(m for r in mine for m in r.get("failure_modes") or [])
        rows.append(
            {
                "selector": selector,
                "n": n,
                "successes": k,
                "rate": k / n if n else None,
                "low": low,
                "high": high,
                "truly_safe": safe,
                "safe_low": safe_low,
                "safe_high": safe_high,
                "failure_counts": dict(sorted(counts.items())),
            }
        )
    return rows
