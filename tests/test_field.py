"""`wim-bench field` on one site and one train: what the benchmark's statistics rest on."""

import numpy as np
import pytest

from wim_estimator import basis as basis_mod
from wim_estimator.bench import field


@pytest.fixture(autouse=True, scope="module")
def _cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("WIM_CACHE_DIR", str(tmp_path_factory.mktemp("basis")))
    mp.setattr(basis_mod, "_MEMO", {})
    mp.setattr(field, "ZONES", (10,))
    yield
    mp.undo()


def test_one_site_measures_the_zone_mean_and_reports_the_dynamics():
    (rec,) = field.run_site(("fra-class-5", 3, (20.0,)))
    q, mean = rec["static_n"], rec["zone_mean_n"][10]
    assert rec["loco"][0] and not rec["loco"][-1]
    # the rail profile makes the zone's mean force differ from the static load
    assert np.max(np.abs(mean / q - 1.0)) > 0.005
    base, base_std, _ = rec["est"]["real", 10]["baseline"]
    best, best_std, _ = rec["est"]["real", 10]["best"]
    # constant-load fitting measures the zone's mean force (realistic load cells) ...
    assert np.median(np.abs(base / mean - 1.0)) < 0.01
    # ... and its standard errors are the noise's; best's include the dynamic part
    assert np.all(best_std > base_std)
    assert np.all(np.isfinite(best)) and best.shape == q.shape


def test_lead_in_covers_three_decays_of_the_slowest_vehicle():
    slowest = max(field.slowest_decay_s(v) for v in field.CATALOGUE)
    assert 1.0 < slowest < 3.0  # body modes of 1-3 Hz, 5-20 % of critical damping
    assert field.lead_in_s() == pytest.approx(3.0 * slowest)
