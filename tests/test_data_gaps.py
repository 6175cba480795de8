"""A gap in the load-cell stream over a train: the axles the samples left cannot weigh
make the passage not weighed (``data_gap``), never an absurd load; a short gap that
leaves every axle measured is weighed as before."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wim_estimator.cli import passages_of
from wim_estimator.conditioning import ConditioningConfig
from wim_estimator.estimate import MAX_GAP_REL_STD, report_passage
from wim_estimator.passage import Passage, passage_kinematics
from wim_msgs_py.vocabulary import PassageFlag
from wim_sim.run import SimRun, run_scenario
from wim_sim.scenario import load_scenario


@pytest.fixture(scope="module")
def ideal() -> tuple[SimRun, Passage]:
    run = run_scenario(load_scenario("paper-8-ideal"))
    (passage,) = passages_of(run, ConditioningConfig())
    return run, passage


def with_gap(p: Passage, from_ns: int, to_ns: int) -> Passage:
    """``p`` with the samples stamped in [from_ns, to_ns) never received."""
    stamps = p.t0_ns + np.round(np.arange(p.n_samples) * 1e9 / p.rate_hz)
    lost = (stamps >= from_ns) & (stamps < to_ns)
    data = p.data.copy()
    data[:, lost] = np.nan
    flags = tuple(sorted({*p.flags, PassageFlag.SAMPLES_MISSING}))
    return dataclasses.replace(p, data=data, covered=p.covered & ~lost, flags=flags)


def crossings_ns(run: SimRun, p: Passage) -> np.ndarray:
    """(n_axles, 2): when each axle is over the first and over the last load cell (ns)."""
    kin = passage_kinematics(p, run.site)
    xs = [c.x_m for c in run.site.channels]
    t = np.stack([kin.time_at_s(min(xs)), kin.time_at_s(max(xs))], axis=1)
    return kin.t0_ns + np.round(t * 1e9).astype(np.int64)


def test_blocks_that_stop_mid_train_give_not_weighed_data_gap(ideal, monkeypatch):
    run, p = ideal
    cross = crossings_ns(run, p)
    # the blocks stop while axle 4 crosses the cells (0.15 s after it reached the first)
    stopped = with_gap(p, int(cross[4, 0]) + 150_000_000, p.t0_ns + 10**11)
    rep = report_passage(stopped, run.site)
    assert (rep.status, rep.reason) == ("not_weighed", "data_gap")
    assert rep.axles == () and np.isnan(rep.train.load_n)
    # without the rule the last axle came out "weighed" at 101 +- 100 kN (truth 167 kN)
    monkeypatch.setattr("wim_estimator.estimate.MAX_GAP_REL_STD", float("inf"))
    blind = report_passage(stopped, run.site)
    assert blind.status == "weighed"
    assert max(a.std_n for a in blind.axles) > MAX_GAP_REL_STD * np.median(
        [a.load_n for a in blind.axles])


def test_a_gap_the_neighbouring_samples_bridge_is_weighed(ideal):
    # A gap from before axle 2 reaches the first cell until axle 5 has left the last:
    # the rail spreads each axle's load to the cells around the zone, and the samples
    # before and after still tell every load (noise-free data: to 0.5 %).
    run, p = ideal
    cross = crossings_ns(run, p)
    truth = np.array([a.load_n for a in run.truth.axles])
    rep = report_passage(with_gap(p, int(cross[2, 0]) - 50_000_000,
                                  int(cross[5, 1]) + 50_000_000), run.site)
    assert rep.status == "weighed" and PassageFlag.SAMPLES_MISSING in rep.flags
    assert np.allclose([a.load_n for a in rep.axles], truth, rtol=0.005)


def test_a_short_gap_leaving_every_axle_measured_is_weighed_as_before(ideal):
    run, p = ideal
    whole = report_passage(p, run.site)
    truth = np.array([a.load_n for a in run.truth.axles])
    cross = crossings_ns(run, p)
    # 0.1 s (one block) while axle 0 is over the cells
    gapped = report_passage(with_gap(p, int(cross[0, 0]), int(cross[0, 0]) + 100_000_000),
                            run.site)
    assert gapped.status == "weighed" and PassageFlag.SAMPLES_MISSING in gapped.flags
    loads = np.array([a.load_n for a in gapped.axles])
    stds = np.array([a.std_n for a in gapped.axles])
    assert np.all(stds <= MAX_GAP_REL_STD * np.median(loads))
    # still right: within 4 reported standard errors (and 1 %) of the simulator's loads
    assert np.all(np.abs(loads - truth) <= np.maximum(4 * stds, 0.01 * truth))
    assert len(gapped.axles) == len(whole.axles)
