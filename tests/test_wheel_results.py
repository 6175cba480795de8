"""The wheels of a passage from the impact channels: the strain buffer's bounds and rules,
and the chain scenario -> bridges -> blocks -> bag -> estimate -> wheel_flat alarm."""

import dataclasses

import numpy as np
import pytest

from wim_estimator.cli import passages_of
from wim_estimator.conditioning import ConditioningConfig
from wim_estimator.estimate import EstimatorConfig, fit_or_not_weighed
from wim_estimator.wheels import StrainBuffer
from wim_msgs_py.bagio import read_records_bag
from wim_msgs_py.errors import RecordError
from wim_msgs_py.jsoncodec import to_json
from wim_msgs_py.records import ImpactChannels, SampleBlock, ShearBridge
from wim_sim.bagexport import write_run_bag
from wim_sim.run import iter_strain_blocks, run_scenario
from wim_sim.scenario import load_scenario

IMP = ImpactChannels((ShearBridge("a", "left", 0.05, 0.55), ShearBridge("b", "left", 0.65, 1.15)),
                     1000.0, 200.0)


def block(k0, n, value=1.0, names=("a", "b")):
    data = np.full((2, n), float(value)) + np.arange(n)[None, :] * 1e-3
    return SampleBlock(10**9 + k0 * 10**6, 1000.0, names, data)


def test_the_strain_buffer_cuts_windows_with_gaps_as_nan_and_drops_repeats():
    buf = StrainBuffer(IMP, max_hold_s=1.0)
    buf.add(block(0, 100))
    buf.add(block(200, 100, 2.0))  # 100 samples missing between
    buf.add(block(0, 100, 9.0))  # a repeat: dropped
    w = buf.window(10**9 + 50 * 10**6, 10**9 + 250 * 10**6)
    assert w.data.shape == (2, 200) and w.data.dtype == np.float32
    assert np.isnan(w.data[:, 50:150]).all() and np.isfinite(w.data[:, 150:]).all()
    assert w.data[0, 0] == pytest.approx(1.05) and w.data[0, 150] == pytest.approx(2.0)
    s = buf.stats
    assert (s.blocks_accepted, s.blocks_duplicate) == (2, 1)
    assert buf.window(0, 10**8) is None  # nothing held there
    with pytest.raises(RecordError, match=r"block\.channels"):
        buf.add(block(400, 10, names=("a", "c")))
    with pytest.raises(RecordError, match=r"block\.rate_hz"):
        buf.add(SampleBlock(2 * 10**9, 2000.0, ("a", "b"), np.zeros((2, 10))))


def test_the_strain_buffer_holds_at_most_its_bound_and_refuses_older_blocks():
    buf = StrainBuffer(IMP, max_hold_s=0.5)  # 500 samples
    for k in range(0, 3000, 100):
        buf.add(block(k, 100))
    assert buf.n_held == 500 and buf.stats.samples_dropped_old == 2500
    with pytest.raises(RecordError, match=r"block\.stamp_ns: .* older than the strain buffer"):
        buf.add(block(1000, 100))
    assert buf.stats.blocks_stale == 1 and buf.n_held == 500
    buf.restart()
    buf.add(block(0, 100))  # after the clock went back: a fresh start
    assert buf.n_held == 100


def flat_scenario(flat: bool):
    over = {} if flat else {"train": {"vehicles": [
        {"type": "shimmns", "id": "31 80 4716 001-5", "load": "loaded"}]}}
    return load_scenario("flat-1", over)


@pytest.fixture(scope="module")
def runs():
    return {flat: run_scenario(flat_scenario(flat)) for flat in (True, False)}


def estimate_all(data, tmp_path, **kw):
    cfg = EstimatorConfig(speeds_mps=(18.0, 20.0, 22.0), cache_dir=tmp_path / "cache")
    return [fit_or_not_weighed(p, data.site, cfg).report
            for p in passages_of(data, ConditioningConfig(**kw))]


def test_a_flat_wheel_is_found_on_its_axle_and_side_and_alarmed(runs, tmp_path):
    (rep,) = estimate_all(runs[True], tmp_path)
    assert rep.status == "weighed" and rep.impact_status == "measured"
    assert len(rep.wheels) == 8 and [w.rail for w in rep.wheels[:2]] == ["left", "right"]
    odd = [w for w in rep.wheels if w.wheel_class != "round"]
    assert [(w.axle_index, w.vehicle_axle, w.rail, w.wheel_class) for w in odd] == [
        (2, 2, "right", "flat")]
    (w,) = odd
    assert w.flat_length_m == pytest.approx(0.05, rel=0.35)
    assert w.impact_spacing_m == pytest.approx(2 * np.pi * 0.46, rel=0.02)
    assert all(x.coverage > 0.5 for x in rep.wheels)
    flats = [a for a in rep.alarms if a.kind == "wheel_flat"]
    assert [a.subject for a in flats] == ["vehicle 31 80 4716 001-5 axle 2 right wheel"]


def test_round_wheels_raise_nothing_and_no_strain_is_not_round(runs, tmp_path):
    (rep,) = estimate_all(runs[False], tmp_path)
    assert rep.impact_status == "measured"
    assert {w.wheel_class for w in rep.wheels} == {"round"}
    assert not [a for a in rep.alarms if a.kind == "wheel_flat"]
    silent = dataclasses.replace(runs[True], impact_samples=None)  # the stream never came
    (rep,) = estimate_all(silent, tmp_path)
    assert (rep.impact_status, rep.wheels) == ("no_strain_data", ())
    assert not [a for a in rep.alarms if a.kind == "wheel_flat"]


def test_the_bag_carries_the_strain_stream_and_estimates_the_same(runs, tmp_path):
    run = runs[True]
    write_run_bag(run, tmp_path / "bag")
    rec = read_records_bag(tmp_path / "bag")
    assert rec.site == run.site and rec.site.impacts is not None
    assert rec.strain_blocks == tuple(iter_strain_blocks(run))
    (from_bag,) = estimate_all(rec, tmp_path)
    (from_run,) = estimate_all(run, tmp_path)
    assert to_json(from_bag) == to_json(from_run)  # NaN-aware, every wheel and alarm
