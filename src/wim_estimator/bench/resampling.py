"""How sure a campaign is of its own figures: the site (cluster) bootstrap.

A field campaign weighs a few trains at each of 20 or so sites, and its figures (a
case's wagon-mass p95, its ratio to the baseline's) are statistics of those few
wagons: with 60 wagons a p95 is the third largest error. The wagons of one site share
its rail and track, so they are not independent draws; the sites are. The percentile
bootstrap over sites (Efron and Tibshirani, "An Introduction to the Bootstrap", 1993,
ch. 13; resampling clusters, Davison and Hinkley, "Bootstrap Methods and their
Application", 1997, sec. 3.8) draws as many sites as there were, with replacement,
recomputes the statistic on their wagons, and reads the interval off the draws'
quantiles. Seeded: a campaign's JSON is the same on every run of the same fits.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

BOOTSTRAP_RESAMPLES = 1000
BOOTSTRAP_LEVEL = 0.90
BOOTSTRAP_SEED = 0


def site_bootstrap(groups: Sequence[np.ndarray], statistic: Callable[[np.ndarray], float],
                   n_resamples: int = BOOTSTRAP_RESAMPLES, level: float = BOOTSTRAP_LEVEL,
                   seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Percentile interval of ``statistic`` over resampled sites.

    Parameters
    ----------
    groups : one (n_i, m) array per site, a row per wagon (m columns: e.g. best's and the
        baseline's error of the wagon); n_i may differ, and may be 0.
    statistic : of the (sum n_i, m) rows of the drawn sites, stacked.
    n_resamples : bootstrap draws (each as many sites as ``groups``, with replacement).
    level : the interval's coverage, in (0, 1).
    seed : of the draws.

    Returns
    -------
    (lo, hi) : the (1 - level)/2 and (1 + level)/2 quantiles of the draws' statistics;
        (nan, nan) with fewer than 2 sites holding a row, or where no draw's statistic was
        finite.

    Example
    -------
    >>> rng = np.random.default_rng(1)
    >>> sites = [rng.normal(size=(3, 1)) for _ in range(40)]
    >>> lo, hi = site_bootstrap(sites, lambda x: float(x.mean()))
    >>> bool(lo < 0.0 < hi)
    True
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level: {level!r} is not within (0, 1)")
    groups = [np.asarray(g, dtype=float) for g in groups]
    if sum(g.shape[0] > 0 for g in groups) < 2:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    draws = np.empty(n_resamples)
    for i in range(n_resamples):
        pick = rng.integers(0, len(groups), len(groups))
        rows = np.concatenate([groups[j] for j in pick])
        draws[i] = statistic(rows) if rows.shape[0] else np.nan
    draws = draws[np.isfinite(draws)]
    if not draws.size:
        return float("nan"), float("nan")
    lo, hi = np.quantile(draws, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return float(lo), float(hi)
