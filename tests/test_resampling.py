"""The site bootstrap: its intervals hold the truth as often as they say, and shrink as
sites are added (truth from the sampling distribution, not from the code)."""

import numpy as np
import pytest

from wim_estimator.bench.resampling import site_bootstrap

WAGONS_PER_SITE = 3


def _campaign(rng: np.random.Generator, sites: int) -> list[np.ndarray]:
    """Per site 3 wagons: best's |error| and the baseline's, each |N(0, s^2)| times the
    site's own factor (wagons of one site share it: clustered, not independent draws);
    best's s is half the baseline's, so the p95 ratio of the population is 0.5."""
    out = []
    for _ in range(sites):
        site = np.exp(0.3 * rng.standard_normal())
        out.append(np.abs(rng.standard_normal((WAGONS_PER_SITE, 2)) * site * [0.5, 1.0]))
    return out


def _ratio(x: np.ndarray) -> float:
    return float(np.percentile(x[:, 0], 95) / np.percentile(x[:, 1], 95))


def test_the_interval_holds_the_population_ratio_as_often_as_it_says():
    """200 campaigns of 20 sites: the 90 % interval of the wagon p95 ratio holds the
    population's 0.5 in 0.80-0.97 of them (binomial sd at 0.9: 0.021; measured 0.925)."""
    rng = np.random.default_rng(5)
    held = [lo <= 0.5 <= hi for lo, hi in (
        site_bootstrap(_campaign(rng, 20), _ratio, n_resamples=300, seed=i)
        for i in range(200))]
    assert 0.80 <= np.mean(held) <= 0.97


def test_the_interval_shrinks_as_one_over_root_sites():
    """4 x the sites, half the width (within 25 %), and still about the truth. (Not at 20
    sites: a p95 of 60 values is an extreme order statistic, not yet in its asymptotic
    regime; 20 -> 80 sites narrows it 1.6 x.)"""
    rng = np.random.default_rng(6)
    widths = {}
    for n in (160, 640):
        ci = [site_bootstrap(_campaign(rng, n), _ratio, n_resamples=200, seed=i)
              for i in range(20)]
        widths[n] = np.median([hi - lo for lo, hi in ci])
        assert np.median([0.5 * (lo + hi) for lo, hi in ci]) == pytest.approx(0.5, rel=0.1)
    assert widths[160] / widths[640] == pytest.approx(2.0, rel=0.25)


def test_sites_not_wagons_are_resampled():
    """Site A has two wagons of error 0, site B one of error 1. Drawing two sites gives
    AA, AB or BB: a mean of 0, 1/3 or 1; drawing three wagons would also give 2/3."""
    groups = [np.zeros((2, 1)), np.ones((1, 1))]
    draws = {round(site_bootstrap(groups, lambda x: float(x.mean()), n_resamples=1,
                                  level=0.5, seed=s)[0], 9) for s in range(60)}
    assert draws == {0.0, round(1.0 / 3.0, 9), 1.0}


def test_the_same_seed_gives_the_same_interval_and_too_few_sites_none():
    rng = np.random.default_rng(7)
    camp = _campaign(rng, 10)
    assert site_bootstrap(camp, _ratio, seed=3) == site_bootstrap(camp, _ratio, seed=3)
    one = site_bootstrap([*camp[:1], np.empty((0, 2))], _ratio)
    assert all(np.isnan(one))
    with pytest.raises(ValueError, match="level"):
        site_bootstrap(camp, _ratio, level=1.0)
