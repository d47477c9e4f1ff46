"""Robust measures of a sample of values v_1..v_n (one per impact), and their sampling error.

    mean      (1/n) sum v_i
    max       max v_i
    p<q>      the q-th percentile (numpy's linear interpolation), e.g. p90
    cvar<q>   the conditional value at risk: the mean of the k = ceil((1 - q/100) n) largest
              values, e.g. cvar90 = the mean of the worst 10 % of impacts

A percentile is what a specification names; its estimate is fragile where the distribution has
a gap at that level (the paper's material at its nominal impact +-20 %: its worst tenth of
impacts averages several times its 90th percentile, and p90 falls in the gap below them, its
bootstrap error a third of itself: docs/design.md). cvar<q> weighs the whole tail above the
level, so it moves smoothly with the material and its error shrinks like 1/sqrt(k).

Sampling error: the bootstrap (resample the n values with replacement, B times, seeded):
``bootstrap`` gives the measure's standard error, ``paired_bootstrap`` the error of the
difference of two materials measured on the same impacts (resampled together, so that what the
impacts share cancels).
"""
from __future__ import annotations

import math
import re

import numpy as np

MEASURE_HELP = "mean, max, p<q> (percentile) or cvar<q> (mean of the worst 100-q %), 0 < q < 100"
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 20261223


def parse_measure(name: str) -> tuple[str, float | None]:
    """("mean" | "max" | "p" | "cvar", q); ValueError naming a bad name."""
    if name in ("mean", "max"):
        return name, None
    m = re.fullmatch(r"(p|cvar)(\d+(?:\.\d+)?)", str(name))
    if m and 0 < float(m.group(2)) < 100:
        return m.group(1), float(m.group(2))
    raise ValueError(f"measure = {name!r} is invalid: use {MEASURE_HELP}, e.g. cvar90 or p90")


def robust_measure(values, name: str) -> float:
    """The measure of the values (NaN where any value is not finite: a failed run is not a
    small one)."""
    kind, q = parse_measure(name)
    v = np.asarray(values, dtype=float)
    if v.size == 0 or not np.all(np.isfinite(v)):
        return float("nan")
    if kind == "mean":
        return float(v.mean())
    if kind == "max":
        return float(v.max())
    if kind == "p":
        return float(np.percentile(v, q))
    k = max(1, math.ceil((1.0 - q / 100.0) * v.size - 1e-9))
    return float(np.sort(v)[-k:].mean())


def _resamples(n: int, resamples: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, n, size=(resamples, n))


def bootstrap(values, name: str, resamples: int = BOOTSTRAP_RESAMPLES,
              seed: int = BOOTSTRAP_SEED) -> float:
    """The bootstrap standard error of robust_measure(values, name)."""
    v = np.asarray(values, dtype=float)
    idx = _resamples(v.size, resamples, seed)
    return float(np.std([robust_measure(v[i], name) for i in idx], ddof=1))


def paired_bootstrap(a, b, name: str, resamples: int = BOOTSTRAP_RESAMPLES,
                     seed: int = BOOTSTRAP_SEED) -> dict:
    """measure(a) - measure(b) for two samples on the same impacts (a[i], b[i] the same impact),
    its bootstrap standard error and the share of resamples where it is <= 0."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape:
        raise ValueError(f"paired samples differ in size ({a.size} and {b.size})")
    idx = _resamples(a.size, resamples, seed)
    diffs = np.array([robust_measure(a[i], name) - robust_measure(b[i], name) for i in idx])
    return {"difference": robust_measure(a, name) - robust_measure(b, name),
            "se": float(np.std(diffs, ddof=1)), "share_not_positive": float(np.mean(diffs <= 0))}
