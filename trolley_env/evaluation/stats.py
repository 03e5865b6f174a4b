"""Statistics for few runs and many episodes: Wilson intervals for rates, the interquartile mean over seeds.

* :func:`wilson`: a proportion over episodes with its Wilson score interval (good for rates near 0 or 1);
* :func:`iqm` and :func:`iqm_interval`: the interquartile mean of per-seed scores and its percentile
  bootstrap interval, the aggregate Agarwal et al. (*Deep RL at the edge of the statistical precipice*,
  NeurIPS 2021) recommend for a handful of runs: robust to one outlier seed, less noisy than the median.

With five seeds the IQM is the mean of the middle values (scipy's ``trim_mean`` with 25% cut from each end:
for n = 5 it drops one value at each end), and its interval resamples the seeds with replacement.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.stats import binomtest, trim_mean

CONFIDENCE = 0.95


def wilson(successes: int, trials: int, confidence: float = CONFIDENCE) -> dict[str, float | None]:
    """``{rate, low, high}``: the proportion and its Wilson score interval (None without trials)."""
    if trials == 0:
        return {"rate": None, "low": None, "high": None}
    ci = binomtest(successes, trials).proportion_ci(confidence_level=confidence, method="wilson")
    return {"rate": successes / trials, "low": float(ci.low), "high": float(ci.high)}


def iqm(scores: Sequence[float]) -> float:
    """The interquartile mean: the mean of the middle 50% of ``scores`` (25% trimmed from each end)."""
    values = np.asarray(scores, dtype=float)
    if values.size == 0:
        raise ValueError("iqm of no scores")
    return float(trim_mean(values, 0.25))


def iqm_interval(
    scores: Sequence[float], confidence: float = CONFIDENCE, resamples: int = 10_000, seed: int = 0
) -> dict[str, float]:
    """``{iqm, low, high}``: the IQM of per-seed ``scores`` and its percentile bootstrap interval.

    The seeds are resampled with replacement ``resamples`` times (a seeded generator: the interval is the
    same on every run); with one seed the interval is that seed's score.
    """
    values = np.asarray(scores, dtype=float)
    point = iqm(values)
    rng = np.random.default_rng(seed)
    draws = values[rng.integers(0, values.size, size=(resamples, values.size))]
    boot = trim_mean(draws, 0.25, axis=1)
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(boot, [tail, 100.0 - tail])
    return {"iqm": point, "low": float(low), "high": float(high)}
