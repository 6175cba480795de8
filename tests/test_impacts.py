"""Wheel impacts: shear bridges read the wheel force, strikes 2 pi R apart make a flat,
the length table inverts, and the alarms name the wheel."""

import math

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.signal import lfilter

from wim_estimator.alarms import FlatLimits, wheel_flat_alarms
from wim_estimator.bench.flats import _calibration_case, default_table, impact_site
from wim_estimator.errors import ConfigError
from wim_estimator.impacts import (
    DetectionLimits,
    ImpactSite,
    ImpactTable,
    WheelClass,
    WheelId,
    WheelResult,
    bridge_forces,
    detect_wheel,
    flat_length,
    repeat_ratio,
    wheel_force,
)
from wim_model.track import build_track, track_preset

RADIUS_M = 0.46
CIRC_M = 2 * math.pi * RADIUS_M


@pytest.fixture(scope="module")
def track():
    return build_track(track_preset("paper"))


def _site(track, damping_s=0.0):
    rail = track.params.rail
    return ImpactSite.cribs(0.0, 3, 0.6, 0.1, sample_rate_hz=10_000.0,
                            shear_n_per_strain=rail.I_m4 * rail.web_thickness_m * rail.G_pa
                            / rail.first_moment_m3, rail_damping_s=damping_s)


def test_a_bridge_reads_the_force_between_its_gauges_statically(track):
    """Statics of the crib: V(x_a) - V(x_b) is the load between the gauges, whatever the
    sleepers carry; a load outside the crib reads ~0."""
    site = _site(track)
    ops = track.strain_operator(site.gauge_x_m, "shear")
    for x0, inside in ((0.75, 1), (0.95, 1), (1.5, 2), (0.3, 0)):
        u = spla.spsolve(sp.csc_matrix(track.K), track.load_vector([(x0, 80e3)]))
        strain = np.repeat((ops @ u)[:, None], 64, axis=1)
        f = bridge_forces(site, strain, 20.0)[:, 32]
        expect = np.zeros(3)
        expect[inside] = 80e3
        np.testing.assert_allclose(f, expect, atol=1e-6 * 80e3)


def test_rail_damping_law_recovers_a_force_the_strain_lags():
    """A Kelvin-Voigt rail: strain = F / (k (1 + beta s)); the bridge reads F back."""
    rate, beta = 10_000.0, 3e-3
    site = ImpactSite.cribs(0.0, 1, 0.6, 0.1, shear_n_per_strain=1.0, rail_damping_s=beta,
                            sample_rate_hz=rate)
    t = np.arange(4000) / rate
    force = 1e5 * np.exp(-0.5 * ((t - 0.2) / 1.5e-3) ** 2)  # a 1.5 ms (1 sigma) pulse
    a = math.exp(-1.0 / (beta * rate))  # exact discretisation of the first-order lag
    lagged = lfilter([1 - a], [1, -a], force)
    strain = np.vstack([lagged, np.zeros_like(lagged)])
    read = bridge_forces(site, strain, 40.0)[0]
    assert lagged.max() < 0.7 * force.max()  # the strain alone misses a third of it
    assert read.max() == pytest.approx(force.max(), rel=0.02)


def test_wheel_force_only_where_one_wheel_is_alone_in_a_bridge(track):
    site = _site(track)
    forces = np.vstack([np.full(5, 1.0), np.full(5, 2.0), np.full(5, 3.0)])
    x = np.array([[0.3, 0.65, 0.9, 1.3, 2.0],
                  [0.35, 0.35, 0.95, 1.5, 2.1]])
    p = wheel_force(site, forces, x)
    # read zones (gauges 0.1 m inside each crib, 5 cm margin): (0.15, 0.45), (0.75, 1.05),
    # (1.35, 1.65); two wheels in one zone are not read, nor a wheel outside every zone
    np.testing.assert_array_equal(np.isnan(p), [[True, True, True, True, True],
                                                [True, False, True, False, True]])
    assert p[1, 1] == 1.0 and p[1, 3] == 3.0


def _strike_signal(positions_m, peak_ratio, q=100e3, v=20.0, rate=10_000.0):
    t = np.arange(int(9.0 / v * rate)) / rate
    rolled = v * t
    p = np.full(t.size, q)
    for s in positions_m:
        p += (peak_ratio - 1) * q * np.exp(-0.5 * ((rolled - s) / 0.02) ** 2)
    return p, rolled


def test_strikes_a_circumference_apart_make_a_flat():
    p, rolled = _strike_signal([1.0, 1.0 + CIRC_M, 1.0 + 2 * CIRC_M], 2.5)
    w = detect_wheel(p, rolled, 100e3, RADIUS_M, 20.0, table=None,
                     wheel=WheelId(2, 0, "v", 2, "right"))
    assert w.wheel_class is WheelClass.FLAT
    assert w.n_impacts == 3
    assert w.impact_spacing_m == pytest.approx(CIRC_M, rel=1e-3)
    assert w.dynamic_ratio == pytest.approx(2.5, rel=1e-3)


def test_a_missed_strike_still_spaces_by_whole_revolutions():
    p, rolled = _strike_signal([0.5, 0.5 + 2 * CIRC_M], 2.0)
    w = detect_wheel(p, rolled, 100e3, RADIUS_M, 20.0, table=None,
                     wheel=WheelId(0, 0, "v", 0, "left"))
    assert w.wheel_class is WheelClass.FLAT and w.n_impacts == 2
    assert w.impact_spacing_m == pytest.approx(CIRC_M, rel=1e-3)


def test_bumps_at_another_spacing_are_out_of_round_and_small_ones_round():
    p, rolled = _strike_signal([0.5, 0.5 + CIRC_M / 3, 0.5 + 2 * CIRC_M / 3], 2.0)
    w = detect_wheel(p, rolled, 100e3, RADIUS_M, 20.0, table=None,
                     wheel=WheelId(0, 0, "v", 0, "left"))
    assert w.wheel_class is WheelClass.OUT_OF_ROUND
    p, rolled = _strike_signal([1.0, 1.0 + CIRC_M], 1.2)
    w = detect_wheel(p, rolled, 100e3, RADIUS_M, 20.0, table=None,
                     wheel=WheelId(0, 0, "v", 0, "left"))
    assert w.wheel_class is WheelClass.ROUND


def _bumps(peaks, q=100e3, v=20.0, rate=10_000.0):
    """P over 12 m of rolling with Gaussian bumps {position (m): peak ratio}."""
    rolled = v * np.arange(int(12.0 / v * rate)) / rate
    p = np.full(rolled.size, q)
    for x, r in peaks.items():
        p += (r - 1) * q * np.exp(-0.5 * ((rolled - x) / 0.02) ** 2)
    return p, rolled


def test_the_repeat_is_the_weaker_of_two_strikes_whole_revolutions_apart():
    # a flat read twice, two revolutions apart (2.0 and 1.6 Q), and a stronger rail spot
    # 0.6 revolutions after the first (2.2 Q) that pairs with neither
    p, rolled = _bumps({1.0: 2.0, 1.0 + 0.6 * CIRC_M: 2.2, 1.0 + 2 * CIRC_M: 1.6})
    assert repeat_ratio(p / 100e3, rolled, CIRC_M, 0.05) == pytest.approx(1.6, abs=1e-3)
    # a gap in the reading (NaN) between them changes nothing; reading out the second
    # strike leaves no pair
    gap = (rolled > 3.0) & (rolled < 4.5)
    assert repeat_ratio(np.where(gap, np.nan, p) / 100e3, rolled, CIRC_M, 0.05) == \
        pytest.approx(1.6, abs=1e-3)
    cut = np.abs(rolled - (1.0 + 2 * CIRC_M)) < 0.3
    assert repeat_ratio(np.where(cut, np.nan, p) / 100e3, rolled, CIRC_M, 0.05) == 1.0
    # rail spots at other distances (1.3, 1.3 and 2.6 revolutions apart): no repeat
    p, rolled = _bumps({1.0: 2.5, 1.0 + 1.3 * CIRC_M: 2.5, 1.0 + 2.6 * CIRC_M: 2.5})
    assert repeat_ratio(p / 100e3, rolled, CIRC_M, 0.05) == 1.0


def test_a_flat_under_the_peak_limit_is_found_by_its_repeat_a_rail_spot_is_not():
    limits = DetectionLimits(speeds_mps=(20.0,), excess=(1.0,), repeat_excess=(0.4,),
                             load_exponent=0.0)
    wheel = WheelId(0, 0, "v", 0, "left")
    flat, rolled = _bumps({1.0: 1.6, 1.0 + CIRC_M: 1.55, 1.0 + 3 * CIRC_M: 1.65})
    w = detect_wheel(flat, rolled, 100e3, RADIUS_M, 20.0, table=None, wheel=wheel,
                     limits=limits)
    assert w.wheel_class is WheelClass.FLAT and w.n_impacts == 3
    w = detect_wheel(flat, rolled, 100e3, RADIUS_M, 20.0, table=None, wheel=wheel,
                     limits=DetectionLimits(speeds_mps=(20.0,), excess=(1.0,),
                                            repeat_excess=None, load_exponent=0.0))
    assert w.wheel_class is WheelClass.ROUND  # the peak alone is under its limit
    spots, rolled = _bumps({1.0: 1.9, 1.0 + 1.4 * CIRC_M: 1.8})
    w = detect_wheel(spots, rolled, 100e3, RADIUS_M, 20.0, table=None, wheel=wheel,
                     limits=limits)
    assert w.wheel_class is WheelClass.ROUND
    with pytest.raises(ConfigError, match=r"limits\.repeat_excess"):
        DetectionLimits(speeds_mps=(20.0,), excess=(1.0,), repeat_excess=(0.4, 0.5))


def test_flat_length_inverts_a_table_and_propagates_its_spread(tmp_path):
    lengths = np.array([0.01, 0.03, 0.05])
    ratio = np.array([[[1.1, 1.5, 2.3]]])  # one load, one speed
    table = ImpactTable(lengths, np.array([20.0]), np.array([100e3]), ratio,
                        np.full_like(ratio, 0.04))
    length, sigma = flat_length(table, 1.9, 20.0, 100e3, site_sigma_rel=0.0)
    assert length == pytest.approx(0.04)
    assert sigma == pytest.approx(0.04 / (0.8 / 0.02))
    _, sigma = flat_length(table, 1.9, 20.0, 100e3, site_sigma_rel=0.1)
    assert sigma == pytest.approx(math.hypot(0.04 / (0.8 / 0.02), 0.004))
    table.to_json(tmp_path / "t.json")
    back = ImpactTable.from_json(tmp_path / "t.json")
    np.testing.assert_array_equal(back.ratio, ratio)
    (tmp_path / "bad.json").write_text(
        '{"lengths_m":[1],"speeds_mps":[1],"loads_n":[1],"ratio":[1, 2],"spread":[1]}')
    with pytest.raises(ConfigError, match=r"impact_table\.ratio"):
        ImpactTable.from_json(tmp_path / "bad.json")


def test_shipped_table_is_what_its_calibration_computes():
    """One cell recomputed from the forward model (the median over the flat angles)."""
    from wim_estimator.bench.flats import TABLE_ANGLES

    table = default_table()
    qi, vi, li = 1, 2, 4  # loaded, 20 m/s, 40 mm
    ratios = [_calibration_case({"case": 0, "seed": 0, "length_mm": 40, "speed_mps": 20.0,
                                 "axle": 1, "side": "left", "load": "loaded",
                                 "angle_rad": 2 * math.pi * a / TABLE_ANGLES, "psd": None,
                                 "noise_ue": 0.0, "perturb": False})
              for a in range(TABLE_ANGLES)]
    assert table.lengths_m[li] == pytest.approx(0.04) and table.speeds_mps[vi] == 20.0
    assert table.ratio[qi, vi, li] == pytest.approx(float(np.median(ratios)), rel=1e-9)
    # longer flats strike harder at every speed once they are past a few mm
    assert np.all(np.diff(table.ratio[:, :, 2:], axis=2) > -0.05)


def test_bad_input_is_named(track):
    site = impact_site(build_track(track_preset("paper")))
    with pytest.raises(ConfigError, match="shear_strain"):
        bridge_forces(site, np.zeros((3, 10)), 20.0)
    bad = np.zeros((2 * len(site.bridges), 10))
    bad[0, 3] = np.nan
    with pytest.raises(ConfigError, match="shear_strain"):
        bridge_forces(site, bad, 20.0)
    with pytest.raises(ConfigError, match="speed_mps"):
        bridge_forces(site, np.zeros((2 * len(site.bridges), 10)), float("inf"))
    with pytest.raises(ConfigError, match="bandwidth_hz"):
        ImpactSite.cribs(0.0, 2, 0.6, 0.1, shear_n_per_strain=1.0, rail_damping_s=0.0,
                         sample_rate_hz=1000.0)


def _impact(ratio, peak_n, length_m=float("nan"), cls=WheelClass.FLAT):
    return WheelResult(7, 1, "31 80 4716 001-5", 3, "right", cls, peak_n, peak_n / ratio, ratio,
                       2, CIRC_M, length_m, 0.005, 0.5)


def test_wheel_flat_alarms_name_the_wheel_and_take_the_worst_limit():
    alarms = wheel_flat_alarms([
        _impact(1.2, 120e3, cls=WheelClass.ROUND),
        _impact(1.2, 500e3, cls=WheelClass.OUT_OF_ROUND),  # FRA: remove (error)
        _impact(1.9, 370e3),                       # FRA: shop (warn)
        _impact(2.2, 410e3, length_m=0.05),        # FRA: remove (error)
        _impact(1.5, 150e3, length_m=0.07),        # 70 mm: error by length
        _impact(1.5, 150e3, length_m=0.02),        # nothing over a limit
    ], passage_id="p1")
    assert [a.severity for a in alarms] == ["error", "warn", "error", "error"]
    assert all(a.kind == "wheel_flat" and a.passage_id == "p1" for a in alarms)
    assert alarms[0].subject == "vehicle 31 80 4716 001-5 axle 3 right wheel"
    assert alarms[2].unit == "N" and alarms[2].limit == 400e3
    # a warn gives the error limit as .limit, and its text the warn limit it crossed
    assert alarms[1].limit == 400e3 and "peak force 370000 N over the warn limit 356000 N" \
        in alarms[1].message
    assert alarms[3].unit == "m" and alarms[3].value == pytest.approx(0.07)
    swedish = wheel_flat_alarms([_impact(1.8, 352e3)], FlatLimits.trafikverket())
    assert [a.severity for a in swedish] == ["error"]
    with pytest.raises(ConfigError, match=r"alarms\.peak_warn_n"):
        FlatLimits(peak_warn_n=500e3)
    with pytest.raises(ConfigError, match=r"alarms\.nope"):
        FlatLimits.from_mapping({"nope": 1.0})


def test_a_simulated_flat_is_found_sized_and_alarmed_on_its_wheel():
    """Forward model (model e, paper track perturbed 5-10 %, FRA class 6 rail, 1 ue noise)
    -> bridges -> detection -> wheel_flat alarm naming the wagon, axle and side."""
    from wim_estimator.bench.flats import run_case

    item = {"case": 7, "seed": 3, "length_mm": 50, "speed_mps": 20.0, "axle": 2,
            "side": "right", "angle_rad": 1.0, "load": "loaded", "psd": "fra-class-6",
            "noise_ue": 1.0, "perturb": True, "table": default_table()}
    rows = run_case(item)
    flagged = [r for r in rows if r["class"] in ("flat", "out_of_round")]
    assert [(r["side"], r["axle"]) for r in flagged] == [("right", 2)]
    hit = flagged[0]
    assert hit["class"] == "flat" and hit["n_impacts"] >= 2
    assert hit["spacing_m"] == pytest.approx(CIRC_M, rel=0.01)
    assert hit["est_length_mm"] == pytest.approx(50, rel=0.35)
    wheel = WheelResult(2, 0, "w0007", 2, "right", WheelClass.FLAT, hit["ratio"] * 110e3,
                        110e3, hit["ratio"], hit["n_impacts"], hit["spacing_m"],
                        hit["est_length_mm"] / 1e3, hit["est_sigma_mm"] / 1e3, 1.0)
    (alarm,) = wheel_flat_alarms([wheel])
    assert alarm.kind == "wheel_flat" and "vehicle w0007 axle 2 right" in alarm.subject


def test_a_wheel_no_bridge_read_is_not_read_not_round_and_raises_nothing():
    p = np.full(500, np.nan)
    w = detect_wheel(p, np.linspace(0, 9, 500), 100e3, RADIUS_M, 20.0, table=None,
                     wheel=WheelId(5, 1, "v", 1, "left"))
    assert w.wheel_class == WheelClass.NOT_READ and w.coverage == 0.0
    assert np.isnan(w.peak_force_n) and w.n_impacts == 0
    assert wheel_flat_alarms([w]) == ()


def test_the_campaign_bounds_are_the_exact_binomial_ones():
    """Closed forms: no miss in n gives the lower bound 0.05^(1/n), no event in n the upper
    bound 1 - 0.05^(1/n); 1 in 2120 is the 0.22 % the campaign of 300 wagons quoted."""
    from wim_estimator.bench.flats import clopper_pearson

    assert clopper_pearson(300, 300)[0] == pytest.approx(0.05 ** (1 / 300))
    assert clopper_pearson(300, 300)[0] > 0.99 > clopper_pearson(298, 298)[0]
    assert clopper_pearson(0, 2995)[1] == pytest.approx(1 - 0.05 ** (1 / 2995))
    assert clopper_pearson(0, 2995)[1] < 0.001 < clopper_pearson(0, 2994)[1]
    assert clopper_pearson(1, 2120)[1] == pytest.approx(0.0022, abs=5e-5)
    lo, hi = clopper_pearson(21, 11_300)
    assert lo < 21 / 11_300 < hi
