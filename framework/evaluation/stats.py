"""Summary statistics of closed-loop episodes: rates with Wilson intervals, latency percentiles,
per-scenario breakdowns. The row layout is what ``barrierflow eval --json`` prints."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from barrierflow.evaluation.rollout import EpisodeResult

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile: two-sided 95 %


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial rate (the interval stays inside [0, 1] and is not
    degenerate at 0 or n successes, unlike the normal approximation)."""
    if n <= 0:
        raise ValueError(f"n={n}: a rate needs at least one trial")
    if not 0 <= successes <= n:
        raise ValueError(f"successes={successes}: expected 0..n={n}")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact at the ends, no rounding
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def _rate(flags: Sequence[bool]) -> tuple[float, list[float]]:
    k, n = int(sum(flags)), len(flags)
    return k / n, list(wilson_interval(k, n))


def _percentile(values: Sequence[float], q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else float("nan")


def _rates(episodes: list[EpisodeResult]) -> dict[str, Any]:
    safety, safety_ci = _rate([e.safe for e in episodes])
    success, success_ci = _rate([e.success for e in episodes])
    both, both_ci = _rate([e.safe and e.success for e in episodes])
    return {
        "episodes": len(episodes),
        "safety": safety,
        "safety_ci": safety_ci,
        "success": success,
        "success_ci": success_ci,
        "safe_success": both,
        "safe_success_ci": both_ci,
    }


def sign_test(only_a: int, only_b: int) -> float:
    """Exact two-sided sign test (McNemar's exact test) of two modes run on the same seeds: the p-value of
    ``only_a`` vs ``only_b`` discordant episodes under "neither mode is better" (Binomial(n, 1/2))."""
    for name, k in (("only_a", only_a), ("only_b", only_b)):
        if isinstance(k, bool) or not isinstance(k, int) or k < 0:
            raise ValueError(f"sign_test({name}={k!r}): expected a count >= 0")
    n, k = only_a + only_b, min(only_a, only_b)
    if n == 0:
        return 1.0
    return min(1.0, 2.0 * sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n)


def paired_success(results: list[EpisodeResult]) -> dict[str, dict[str, dict[str, Any]]]:
    """Per mode, against every other mode on the seeds both ran: the episodes only this mode solves, only the
    other solves, and the sign test's p-value. Closed loops are chaotic: at 50 seeds a 95 % interval is ±10
    points, while the same seeds pair the modes episode by episode."""
    by_mode: dict[str, dict[int, bool]] = {}
    for r in results:
        by_mode.setdefault(r.mode, {})[r.seed] = r.success
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for mode, mine in by_mode.items():
        out[mode] = {}
        for other, theirs in by_mode.items():
            if other == mode:
                continue
            seeds = mine.keys() & theirs.keys()
            only_this = sum(mine[s] and not theirs[s] for s in seeds)
            only_other = sum(theirs[s] and not mine[s] for s in seeds)
            out[mode][other] = {"seeds": len(seeds), "only_this": only_this, "only_other": only_other,
                                "p_value": sign_test(only_this, only_other)}
    return out


def summarize(results: list[EpisodeResult]) -> list[dict[str, Any]]:
    """One row per mode (in first-seen order): rates with Wilson 95 % intervals, mean min h,
    chunk latency p50/p95 (policy + filter), the filter's own time per chunk p50/p99, the
    tracking error (tool frame in metres, joints in action units), ``by_scenario`` rates and
    ``paired_success`` against every other mode (:func:`paired_success`)."""
    rows = []
    paired = paired_success(results)
    for mode in dict.fromkeys(r.mode for r in results):
        eps = [r for r in results if r.mode == mode]
        chunk_ms = [t for e in eps for t in e.chunk_ms]
        filter_ms = [t for e in eps for t in e.filter_ms]
        row = {"mode": mode, **_rates(eps)}
        row |= {
            "mean_min_h": float(np.mean([e.min_h for e in eps])),
            "ms_per_chunk_p50": _percentile(chunk_ms, 50),
            "ms_per_chunk_p95": _percentile(chunk_ms, 95),
            "filter_ms_per_chunk_p50": _percentile(filter_ms, 50),
            "filter_ms_per_chunk_p99": _percentile(filter_ms, 99),
            "max_tracking_error": max(e.max_tracking_error for e in eps),
            "tracking_error_p95": _percentile([t for e in eps for t in e.tracking_error], 95),
            "max_joint_tracking_error": max(e.max_joint_tracking_error for e in eps),
        }
        scenarios = sorted({e.scenario for e in eps if e.scenario})
        row["by_scenario"] = {s: _rates([e for e in eps if e.scenario == s]) for s in scenarios}
        row["paired_success"] = paired[mode]
        rows.append(row)
    return rows
