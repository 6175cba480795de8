"""`wim-bench field` on one site and one train: what the benchmark's statistics rest on."""

import copy
import json
import math
import pickle
from dataclasses import replace

import numpy as np
import pytest

from wim_estimator import basis as basis_mod
from wim_estimator.bench import field
from wim_estimator.dynamic import DynamicTable, StaticSolution, weigh_dynamic
from wim_estimator.solver import COV_BAND, Solution
from wim_model.vehicles import catalogue_vehicle


@pytest.fixture(autouse=True, scope="module")
def _cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("WIM_CACHE_DIR", str(tmp_path_factory.mktemp("basis")))
    mp.setattr(basis_mod, "_MEMO", {})
    mp.setattr(field, "ZONES", (10,))
    yield
    mp.undo()


@pytest.fixture(scope="module")
def one_site():
    """One site's day at 20 m/s on class 5 (`run_site`'s records, not yet weighed)."""
    return field.run_site(("fra-class-5", 3, (20.0,)))


def test_one_site_measures_the_zone_mean_and_reports_the_dynamics(one_site):
    recs = copy.deepcopy(one_site)
    field.weigh_site(recs, DynamicTable.load())
    rec = recs[0]
    q, mean = rec["static_n"], rec["zone_mean_n"][10]
    assert rec["loco"][0] and not rec["loco"][-1]
    # the rail profile makes the zone's mean force differ from the static load
    assert np.max(np.abs(mean / q - 1.0)) > 0.005
    base, base_std, _, _ = rec["est"]["real", 10]["baseline"]
    best, best_std, _, _ = rec["est"]["real", 10]["best"]
    # constant-load fitting measures the zone's mean force (realistic load cells) ...
    assert np.median(np.abs(base / mean - 1.0)) < 0.01
    # ... and its standard errors are the noise's; best's include the dynamic part
    assert np.all(best_std > base_std)
    assert np.all(np.isfinite(best)) and best.shape == q.shape
    # what the noise alone leaves in each vehicle's mass: the seed's cells (60 x the
    # realistic ones' noise: 5 % of range uniform, a / sqrt(3), against 0.05 % Gaussian)
    # leave 60 x as much; the modal fit's more unknowns leave more than constant loads
    for lc in ("seed", "real"):
        floor = rec["floor"][lc, 10]
        assert np.all(floor["modes"] > floor["constant"]) and np.all(floor["constant"] > 0)
    ratio = rec["floor"]["seed", 10]["constant"] / rec["floor"]["real", 10]["constant"]
    np.testing.assert_allclose(ratio, 100.0 / np.sqrt(3.0), rtol=0.05)


def test_p95_of_gaussian_errors():
    # one standard error: the two-sided 95 % point of a normal, 1.96 sigma
    assert field.gaussian_p95(np.full(10, 2.0)) == pytest.approx(2.0 * 1.959964, rel=1e-6)
    # a mixture: half the wagons of std 1, half of std 3
    mixed = np.r_[np.full(50, 1.0), np.full(50, 3.0)]
    # P(|e| > x) = (erfc(x / sqrt 2) + erfc(x / 3 sqrt 2)) / 2 = 0.05: checked by sampling
    draws = np.abs(np.random.default_rng(1).normal(size=(2, 400_000)) * np.array([[1.0], [3.0]]))
    assert field.gaussian_p95(mixed) == pytest.approx(np.percentile(draws, 95), rel=0.01)


def test_best_learns_the_site_from_its_slow_trains_and_weighs_the_fast_ones_on_it():
    """`site_solve` on a site's day of constant forces (model a, nothing bounces): the
    5 m/s train is weighed on its own site fit and teaches the site; the 20 m/s train is
    weighed on the learnt site without a site fit of its own, as well as by its own fit
    (the stiffnesses are the track's, whatever the speed), while the baseline refits."""
    day = field.run_site(("fra-class-5", 3, (5.0, 20.0), False))
    slow, fast = day
    for key, (sol, _) in slow["fits"].items():
        np.testing.assert_array_equal(sol.loads_n, slow["baseline"][key].loads_n)
    for key, (sol, _) in fast["fits"].items():
        base = fast["baseline"][key]
        assert sol.site_delta.size == 0 and base.site_delta.size > 0
        assert not np.array_equal(sol.loads_n, base.loads_n)
    q = fast["static_n"]
    rms = {e: float(np.sqrt(np.mean((s.loads_n / q - 1.0) ** 2)))
           for e, s in (("learnt", fast["fits"]["real", 10][0]),
                        ("own", fast["baseline"]["real", 10]))}
    print("20 m/s, constant forces, realistic cells, axle rms (1):", rms)
    assert rms["learnt"] < 1e-3 and rms["learnt"] < 1.2 * rms["own"]


def test_lead_in_covers_three_decays_of_the_slowest_vehicle():
    slowest = max(field.slowest_decay_s(v) for v in field.CATALOGUE)
    assert 1.0 < slowest < 3.0  # body modes of 1-3 Hz, 5-20 % of critical damping
    assert field.lead_in_s() == pytest.approx(3.0 * slowest)


# Synthetic field records: the fits' errors drawn from a known law, so that the table
# `calibrate` finds and the coverage `weigh_site` gives can be checked against it.
TRUE_T = {"loco_bobo": (0.01, 0.03), "shimmns:loaded": (0.02, 0.008), "sgns:empty": (0.015, 0.03)}
# each kind's modal energy on the reference rail at 20 m/s, and what the noise adds to it
TRUE_D = {"loco_bobo": 2e-4, "shimmns:loaded": 5e-4, "sgns:empty": 1e-3}
TRUE_N = 1e-4
TRAIN = (("loco_bobo", 105e3), ("shimmns", 110e3), ("sgns", 23e3), ("shimmns", 110e3))
RHO, FIT = 0.6, 0.001  # within-vehicle correlation, the fit's relative standard error


def _records(rng: np.random.Generator, first_site: int, sites: int, common_mps2: float = 0.0,
             common_rel: float = 0.0, gain_rel: float = 0.0,
             profile_t: dict[str, float] | None = None, alone_rel: float = 0.0,
             untaught_rel: float = 0.0, untaught_gain: float = 0.0) -> list[list[dict]]:
    """Per site a train at 10, 20, 40 m/s; ``common_mps2``: the rms at 20 m/s on the
    reference rail of an acceleration common to every wheelset of a train (its error
    m_u a, the same for both estimators), growing as the errors do with speed;
    ``common_rel``: the same of a relative error common to the train's loads (Q u);
    ``gain_rel``: the rms of a relative error common to them on any rail, at any speed;
    ``profile_t``: per kind the rms error of a third estimate (the rail profile fit's) at
    20 m/s, fitted only above 10 m/s; ``alone_rel``: the rms at 20 m/s on the reference
    rail of a relative error common to the train's loads in that fit without the site's
    rail only (``profile_alone_n``), growing as the errors do with speed; ``untaught_rel``,
    ``untaught_gain``: the same and one on any rail, at any speed, in every estimate of
    the passage as a site that has learnt nothing weighs it (``untaught``, above 10 m/s:
    its loads, modes and fit alone)."""
    mu = np.repeat([0.5 * catalogue_vehicle(t).unsprung_mass_kg for t, _ in TRAIN], 4)
    out = []
    for s in range(sites):
        rail = "fra-class-6" if s % 2 else "fra-class-5"
        rough = field.amplitude(rail) * float(np.exp(0.2 * rng.standard_normal()))
        site = []
        for v in (10.0, 20.0, 40.0):
            veh = np.repeat(np.arange(len(TRAIN)), 4)
            q = np.repeat([w for _, w in TRAIN], 4)
            kinds = ["loco_bobo", "shimmns:loaded", "sgns:empty", "shimmns:loaded"]
            fits = []
            a = common_mps2 * (v / 20.0) ** 1.5 * rough * rng.standard_normal()
            # drawn only when asked for: the other tests keep their draws
            u = (common_rel * (v / 20.0) ** 1.5 * rough * rng.standard_normal()
                 + gain_rel * rng.standard_normal()) if common_rel or gain_rel else 0.0
            laws = [[TRUE_T[kinds[k]][est] for k in veh] for est in (0, 1)]
            if profile_t is not None and v > 10.0:
                laws.append([profile_t[kinds[k]] for k in veh])
            for law in laws:
                t = np.array(law) * (v / 20.0) ** 1.5 * rough
                shared = np.repeat(rng.standard_normal(len(TRAIN)), 4)
                z = np.sqrt(RHO) * shared + np.sqrt(1 - RHO) * rng.standard_normal(q.size)
                fits.append(q * (1 + t * z + FIT * rng.standard_normal(q.size) + u) + mu * a)
            band = np.zeros((q.size, 2 * COV_BAND + 1))
            band[:, COV_BAND] = (FIT * q) ** 2
            sol = Solution(fits[0], FIT * q, band, float(np.sqrt(band[:, COV_BAND].sum())),
                           np.zeros(1), np.ones(1), np.ones(1, dtype=bool), 1.0, 1.0)
            # energies of a bounce of random size (log-normal, mean 1), as the errors
            # scaled by the site's roughness squared
            energy = np.array([TRUE_D[kinds[k]] * (v / 20.0) ** 2 * rough**2
                               * rng.lognormal(-0.125, 0.5) + TRUE_N for k in range(4)])
            st = StaticSolution(fits[1], FIT * q, np.diag((FIT * q) ** 2), np.zeros(0),
                                np.ones(len(TRAIN), dtype=bool), energy,
                                profile_loads_n=fits[2] if len(fits) > 2 else None)
            rec = {"rail_class": rail, "site": first_site + s, "speed_mps": v,
                   "static_n": q, "vehicle": veh, "types": tuple(t for t, _ in TRAIN),
                   "loco": veh == 0, "zone_mean_n": {10: q}, "fits": {("real", 10): (sol, st)}}
            if alone_rel and len(fits) > 2:
                w = alone_rel * (v / 20.0) ** 1.5 * rough * rng.standard_normal()
                rec["profile_alone_n"] = {"real": fits[2] + q * w}
            if (untaught_rel or untaught_gain) and len(fits) > 2:
                w_u = (untaught_rel * (v / 20.0) ** 1.5 * rough * rng.standard_normal()
                       + untaught_gain * rng.standard_normal())
                rec["untaught"] = {"real": (
                    replace(sol, loads_n=sol.loads_n + q * w_u),
                    replace(st, loads_n=st.loads_n + q * w_u, profile_loads_n=rec.get(
                        "profile_alone_n", {"real": fits[2]})["real"] + q * w_u,
                        profile_rail=False, site_learnt=False))}
            site.append(rec)
        out.append(site)
    return out


def test_the_calibrated_table_tells_the_truth_on_other_sites():
    """`calibrate` on 60 sites finds each kind's error law (Gaussian here: the factor
    that makes 2 sigma cover 95 % is 1, so the table is the rms; a vehicle's mass error
    the mean of 4 axles' errors correlated by RHO); on 60 other sites the errors
    `weigh_site` reports (the table, scaled by the roughness each site learns from its
    locomotives) cover 2 sigma as a calibrated Gaussian does, for axles and for wagons,
    and `best` takes the better estimate of each kind (modes for the loaded Shimmns)."""
    rng = np.random.default_rng(11)
    table = field.calibrate([r for s in _records(rng, 0, 60) for r in s], "test")
    zone = table.zone(10)
    # the energy's parts: the noise's and the dynamics' on the reference rail (the
    # sites' mean square roughness over their rails' amplitudes is ~1.04), at 20 m/s
    for kind, d in TRUE_D.items():
        assert zone.energy[kind]["dynamic"][1] == pytest.approx(d, rel=0.25), kind
        assert zone.energy[kind]["noise"][1] == pytest.approx(TRUE_N, abs=0.15 * d), kind
    for kind, (t_const, t_modes) in TRUE_T.items():
        for level, share in (("axle", 1.0), ("vehicle", np.sqrt(RHO + (1 - RHO) / 4))):
            got = zone.kinds[kind]["constant"][level][1], zone.kinds[kind]["modes"][level][1]
            # the sites' rms roughness over their rails' reference amplitudes is ~1.02
            assert got == pytest.approx((t_const * share, t_modes * share), rel=0.2), kind
    assert zone.kind_rho < 0.1  # the synthetic vehicles are independent
    test = _records(rng, 1000, 60)
    for site in test:
        field.weigh_site(site, table)
    recs = [r for s in test for r in s]
    stats = {e: field._stats(field._errors(recs, ("real", 10), e)) for e in field.ESTIMATORS}
    assert 0.92 <= stats["best"]["coverage_2sigma"] <= 0.98
    assert 0.90 <= stats["best"]["wagon_coverage_2sigma"] <= 0.98
    assert stats["baseline"]["coverage_2sigma"] < 0.3  # the fit's errors alone
    assert stats["best"]["wagon_mass_error_pct_p95"] < stats["baseline"][
        "wagon_mass_error_pct_p95"]


def _mixed_parity(sites: list[list[dict]]) -> list[list[dict]]:
    """`_records`' sites with seeds whose parity is not their rail's (there class follows
    the seed's parity): seeds 0, 2 | 5, 7 | 8, 10 | ..., unique, both rails in each fold."""
    for s, site in enumerate(sites):
        for r in site:
            r["site"] = 2 * s + (s // 2) % 2
    return sites


def test_cross_validation_weighs_each_site_with_a_table_of_the_others_only():
    """`cross_validate` weighs the even seeds with a table of the odd ones and back: a site
    made absurd (its errors 30 x) changes nothing of its own fold's other sites, changes
    the other fold's (its table learnt from it); and out of sample, on 120 sites, the
    error bars still cover 2 sigma as a calibrated Gaussian does."""
    rng = np.random.default_rng(13)
    sites = _mixed_parity(_records(rng, 0, 120))
    bad = copy.deepcopy(sites)
    for r in bad[0]:  # seed 0: even
        sol, st = r["fits"]["real", 10]
        q = r["static_n"]
        r["fits"]["real", 10] = (replace(sol, loads_n=q + 30.0 * (sol.loads_n - q)),
                                 replace(st, loads_n=q + 30.0 * (st.loads_n - q)))
    for s in (sites, bad):
        field.cross_validate(s)

    def best(site):
        return np.concatenate([r["est"]["real", 10]["best"][1] for r in site])

    even = [k for k, s in enumerate(sites) if s[0]["site"] % 2 == 0]
    odd = [k for k, s in enumerate(sites) if s[0]["site"] % 2 == 1]
    for k in even[1:]:
        np.testing.assert_array_equal(best(bad[k]), best(sites[k]))
    assert all(not np.allclose(best(bad[k]), best(sites[k]), rtol=1e-3) for k in odd)
    recs = [r for s in sites for r in s]
    stats = field._stats(field._errors(recs, ("real", 10), "best"))
    assert 0.92 <= stats["coverage_2sigma"] <= 0.98
    assert 0.90 <= stats["wagon_coverage_2sigma"] <= 0.98


def test_cross_validation_needs_both_rails_in_each_fold(capsys):
    sites = _records(np.random.default_rng(14), 0, 4)  # class 5 even, class 6 odd
    with pytest.raises(SystemExit, match=r"--cross-validate: no site of .*fra-class-6.* even"):
        field.cross_validate(sites)
    with pytest.raises(SystemExit):
        field.main(["--cross-validate", "--table", "t.json", "--fits", "f.pkl"])
    assert "not with --table or --calibrate" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # refused before anything is simulated
        field.main(["--cross-validate", "--sites", "1"])
    assert "--sites >= 2" in capsys.readouterr().err


def test_a_third_estimate_is_tabled_and_taken_where_it_is_the_better():
    """With the rail profile fit's loads beside the others (above 10 m/s; below it the
    constant loads stand for it), `calibrate` tables its error law too, and `weigh_site`
    takes it for the kinds whose profile error is the smallest (the Bo'Bo' and the empty
    Sgns here), the modes for the loaded Shimmns, and the error bars still cover."""
    profile_t = {"loco_bobo": 0.004, "shimmns:loaded": 0.012, "sgns:empty": 0.006}
    rng = np.random.default_rng(12)
    table = field.calibrate([r for s in _records(rng, 0, 60, profile_t=profile_t) for r in s],
                            "test")
    zone = table.zone(10)
    for kind, t in profile_t.items():
        # 10 m/s: the constant loads (the same errors, shrunk towards their own kind's
        # factor); 20 m/s: the profile fit's law (an rms at the axle)
        got = zone.kinds[kind]["profile"]["axle"]
        assert got[0] == pytest.approx(zone.kinds[kind]["constant"]["axle"][0], rel=0.05)
        assert got[1] == pytest.approx(t, rel=0.2), kind
    test = _records(rng, 1000, 60, profile_t=profile_t)
    chosen = []
    for site in test:
        field.weigh_site(site, table)
        for r in site:
            if r["speed_mps"] == 20.0:
                sol, st = r["fits"]["real", 10]
                kinds = field._kinds(table, zone, r, sol)
                chosen.append(weigh_dynamic(sol, st, r["vehicle"], kinds, 20.0, table, zone,
                                            1.0).estimator)
    assert set(chosen) == {("profile", "modes", "profile", "modes")}
    recs = [r for s in test for r in s]
    stats = {e: field._stats(field._errors(recs, ("real", 10), e)) for e in field.ESTIMATORS}
    assert 0.92 <= stats["best"]["coverage_2sigma"] <= 0.98
    assert 0.90 <= stats["best"]["wagon_coverage_2sigma"] <= 0.98


def test_a_common_acceleration_is_found_and_makes_the_train_errors_true():
    """Every wheelset of a train gains m_u a (a of rms 1.2 m/s^2 at 20 m/s on the
    reference rail, as v^1.5): `calibrate` on 120 sites finds A per speed from the
    products of the errors of axles of different vehicles, within its sampling error
    (the vehicles' own errors are most of each product: over seeds 12-14, 0.95-1.26 of
    the truth, the sites' rms roughness over their rails' amplitudes ~1.04 included;
    0.0-0.7 m/s^2 found when there is none); and with it the trains' reported errors
    cover 2 sigma as a calibrated Gaussian does; the same table without it under-covers
    the trains (their axles' errors, all one sign of the common part, add up)."""
    rng = np.random.default_rng(12)
    table = field.calibrate([r for s in _records(rng, 0, 120, 1.2) for r in s], "test")
    zone = table.zone(10)
    want = [1.2 * (v / 20.0) ** 1.5 for v in table.speeds_mps]
    assert zone.common == pytest.approx(want, rel=0.3)
    test = _records(rng, 1000, 60, 1.2)
    coverage = {}
    for name, t in (("common", table), ("none", replace(table, zones={10: (
            replace(zone, common=()),)}))):
        sites = copy.deepcopy(test)
        for site in sites:
            field.weigh_site(site, t)
        recs = [r for s in sites for r in s]
        coverage[name] = field._stats(field._errors(recs, ("real", 10), "best"))
    assert 0.90 <= coverage["common"]["train_coverage_2sigma"] <= 0.99
    assert 0.92 <= coverage["common"]["coverage_2sigma"] <= 0.98
    assert coverage["none"]["train_coverage_2sigma"] < 0.85


def _weighed_stats(sites: list[list[dict]], tables: dict[str, DynamicTable], estimator: str
                   ) -> dict[str, dict[str, float]]:
    """Per named table, ``estimator``'s statistics of ``sites`` (a copy each) weighed with it."""
    out = {}
    for name, table in tables.items():
        weighed = copy.deepcopy(sites)
        for site in weighed:
            field.weigh_site(site, table)
        out[name] = field._stats(field._errors([r for s in weighed for r in s], ("real", 10),
                                               estimator))
    return out


def test_a_common_relative_error_and_a_gain_are_told_apart_and_make_the_train_errors_true():
    """Every axle of a train gains Q u, u = C(v) a x + s y (x, y standard normal per train;
    C 0.8 % at 20 m/s on the reference rail, as v^1.5, a the site's roughness; s 0.2 %
    on any rail: the site model's gain): `calibrate` on 120 sites finds C per speed and s
    from the products of the errors of axles of different vehicles (the two rails'
    amplitudes tell them apart) within their sampling error (s at 10-20 m/s: at 40 the
    vehicles' own errors, 2.8 x those at 20, leave it anywhere in 0-0.8 %), and a common
    acceleration only of the size of its sampling error; with them the trains' reported
    errors cover 2 sigma (seeds 21-23: 0.956-0.994 of 180 trains), without them the
    trains under-cover (0.81-0.86: their axles' errors share u's sign)."""
    rng = np.random.default_rng(22)
    table = field.calibrate([r for s in _records(rng, 0, 120, common_rel=0.008, gain_rel=0.002)
                             for r in s], "test")
    zone = table.zone(10)
    assert zone.common_rel == pytest.approx(
        [0.008 * (v / 20.0) ** 1.5 for v in table.speeds_mps], rel=0.3)
    assert zone.gain[:2] == pytest.approx([0.002, 0.002], rel=0.3)
    assert max(zone.common[:2]) < 0.35  # m/s^2, against the 1.2 of the acceleration test
    test = _records(rng, 1000, 60, common_rel=0.008, gain_rel=0.002)
    coverage = _weighed_stats(test, {"common": table, "none": replace(table, zones={10: (
        replace(zone, common_rel=(), gain=()),)})}, "best")
    assert 0.90 <= coverage["common"]["train_coverage_2sigma"] <= 0.99
    assert 0.92 <= coverage["common"]["coverage_2sigma"] <= 0.98
    assert coverage["none"]["train_coverage_2sigma"] < 0.87


def test_a_site_first_fast_trains_share_the_error_of_a_rail_it_does_not_know():
    """A profile fit without the site's rail mistakes part of it for the loads of the
    whole train: every axle of its alone fit gains Q w beyond what the fit given the rail
    shares (u, C 0.2 % at 20 m/s), w 0.5 % at 20 m/s on the reference rail, both as
    v^1.5. `calibrate` (120 sites) finds the alone fits' C, sqrt(0.2^2 + 0.5^2) = 0.54 %
    at 20 m/s, within its sampling error, and 10 m/s's (no profile fit there) the same as
    the fits given the rail; on 60 other sites weighed as their first trains
    (`weigh_site`'s ``first_trains``), the trains' reported errors cover 2 sigma with it
    (seeds 31-34: 0.933-0.956 of 180 trains) and under-cover without it (0.800-0.872),
    the axles' coverage within the goal's band (0.919-0.947)."""
    rng = np.random.default_rng(32)
    profile_t = {k: 0.001 for k in TRUE_T}
    laws = {"common_rel": 0.002, "profile_t": profile_t, "alone_rel": 0.005}
    table = field.calibrate([r for s in _records(rng, 0, 120, **laws) for r in s], "test")
    zone = table.zone(10)
    v = np.array(table.speeds_mps)
    assert zone.common_rel[1:] == pytest.approx(0.002 * (v[1:] / 20.0) ** 1.5, rel=0.3)
    assert zone.common_rel_alone[1:] == pytest.approx(
        np.hypot(0.002, 0.005) * (v[1:] / 20.0) ** 1.5, rel=0.3)
    assert zone.common_rel_alone[0] == pytest.approx(zone.common_rel[0], rel=1e-9)
    test = _records(rng, 1000, 60, **laws)
    coverage = _weighed_stats(test, {"alone": table, "given": replace(table, zones={10: (
        replace(zone, common_rel_alone=()),)})}, "first_trains")
    assert 0.90 <= coverage["alone"]["train_coverage_2sigma"] <= 0.99
    assert 0.90 <= coverage["alone"]["coverage_2sigma"] <= 0.98
    assert coverage["given"]["train_coverage_2sigma"] < 0.90
    # weighing a passage as a first train teaches the site nothing: without fits alone
    # it is best's weighing, to the bit
    plain = _records(rng, 2000, 4, **laws)
    for site in plain:
        for rec in site:
            rec.pop("profile_alone_n", None)
        field.weigh_site(site, table)
    for rec in (r for s in plain for r in s):
        for got, want in zip(rec["est"]["real", 10]["first_trains"],
                             rec["est"]["real", 10]["best"], strict=True):
            np.testing.assert_array_equal(got, want)


def test_a_new_site_fast_trains_share_the_error_of_a_track_it_has_not_learnt():
    """A fast train at a site that has learnt nothing from a slow one is fitted on its own
    site fit, which takes part of the bounce for the track: every estimate of the
    passage gains Q w_u, w_u = C_u(v) a x + s_u y (C_u 0.6 % at 20 m/s on the reference
    rail, as v^1.5; s_u 0.3 % on any rail), beyond the fit alone's own (0.5 %) and what
    every fit shares (0.2 %). `calibrate` (120 sites) finds C of those passages (sqrt(0.2^2
    + 0.5^2 + 0.6^2) = 0.81 % at 20 m/s) and s_u such that their train-wide error on each
    rail is the truth's within its sampling error (0.84-1.17 of it), and takes 20 m/s's
    at 10 m/s (a site learns from its trains there); on 60 other sites weighed so
    (`weigh_site`'s ``untaught``) the trains' reported errors cover 2 sigma with them
    (seeds 41-44: 0.911-0.956 of 180 trains, the 60 at 10 m/s best's) and under-cover
    without (0.772-0.889); at 10 m/s it is best's weighing, to the bit."""
    rng = np.random.default_rng(42)
    laws = {"common_rel": 0.002, "profile_t": {k: 0.001 for k in TRUE_T}, "alone_rel": 0.005,
            "untaught_rel": 0.006, "untaught_gain": 0.003}
    table = field.calibrate([r for s in _records(rng, 0, 120, **laws) for r in s], "test")
    zone = table.zone(10)
    # the train-wide error of such a passage on either rail (C_u and s_u one by one are
    # less sure: seeds 41-44 found C_u 0.63-1.01 %, s_u 0-0.36 % at 20 m/s)
    for rail in field.RAIL_CLASSES:
        a = field.amplitude(rail)
        want = np.hypot(a * np.sqrt(0.002**2 + 0.005**2 + 0.006**2), 0.003)
        assert np.hypot(a * zone.common_rel_untaught[1], zone.gain_untaught[1]) == \
            pytest.approx(want, rel=0.25), rail
    assert zone.common_rel_untaught[0] == zone.common_rel_untaught[1]
    assert zone.gain_untaught[0] == zone.gain_untaught[1]
    # what a passage's weighing adds, against the closed form of `common_rel`
    k = 0.8
    assert table.common_rel(zone, 20.0, k, rail_known=False, site_learnt=False) == \
        pytest.approx(math.sqrt((k * zone.common_rel_untaught[1]) ** 2 + zone.gain[1] ** 2
                                + zone.gain_untaught[1] ** 2), rel=1e-12)
    test = _records(rng, 1000, 60, **laws)
    coverage = _weighed_stats(test, {"untaught": table, "learnt": replace(table, zones={10: (
        replace(zone, common_rel_untaught=(), gain_untaught=()),)})}, "untaught")
    assert 0.90 <= coverage["untaught"]["train_coverage_2sigma"] <= 0.99
    assert 0.90 <= coverage["untaught"]["coverage_2sigma"] <= 0.99
    assert coverage["learnt"]["train_coverage_2sigma"] < 0.90
    weighed = copy.deepcopy(test[:4])
    for site in weighed:
        field.weigh_site(site, table)
    for rec in (r for s in weighed for r in s if r["speed_mps"] <= 10.0):
        for got, want in zip(rec["est"]["real", 10]["untaught"], rec["est"]["real", 10]["best"],
                             strict=True):
            np.testing.assert_array_equal(got, want)


def test_fits_round_trip_and_bad_files(tmp_path):
    sites = [[{"site": 1, "speed_mps": 5.0, "x": np.arange(3.0)}], [{"site": 2}]]
    field.save_fits(tmp_path / "a.pkl", sites[:1], 12.5, "first")
    field.save_fits(tmp_path / "b.pkl", sites[1:], 7.5, "second")
    got, cpu, source = field.load_fits([tmp_path / "a.pkl", tmp_path / "b.pkl"])
    assert [s[0]["site"] for s in got] == [1, 2] and cpu == 20.0
    assert source == "first; second"
    np.testing.assert_array_equal(got[0][0]["x"], np.arange(3.0))
    (tmp_path / "bad.pkl").write_bytes(b"not a pickle")
    (tmp_path / "other.pkl").write_bytes(pickle.dumps({"schema": "x"}))
    for name in ("bad.pkl", "other.pkl", "missing.pkl"):
        with pytest.raises(SystemExit, match=f"--fits .*{name}"):
            field.load_fits([tmp_path / name])


def _no_bare_nan(token):
    raise AssertionError(f"--json wrote {token}: not JSON (RFC 8259)")


def test_the_bench_weighs_saved_fits_and_states_the_noise_bound(one_site, tmp_path, capsys):
    # the same day as a class 6 site too: the report needs both rails (plumbing only)
    sites = [copy.deepcopy(one_site), [dict(r, rail_class="fra-class-6") for r in one_site]]
    field.save_fits(tmp_path / "fits.pkl", sites, 3.0, "one site")
    assert field.main(["--fits", str(tmp_path / "fits.pkl"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out, parse_constant=_no_bare_nan)
    s = doc["summary"]
    assert s["campaign_s"] is None and s["campaign_cpu_s"] == 3.0 and s["fits"] == "one site"
    for lc in field.LOAD_CELLS:
        b = doc["bounds"][f"fra-class-5/20/{lc}"]
        floor = one_site[0]["floor"][lc, 10]
        veh, q = one_site[0]["vehicle"], one_site[0]["static_n"]
        wagons = np.unique(veh[~one_site[0]["loco"]])
        mass = np.array([q[veh == k].sum() for k in wagons])
        assert b["wagon_noise_floor_pct_p95"] == pytest.approx(
            field.gaussian_p95(100.0 * floor["constant"][wagons] / mass))
        assert b["wagon_modal_floor_pct_p95"] > b["wagon_noise_floor_pct_p95"]
        # the bounce's bound: the modal model at the bounce's own variance, a sqrt(D)
        # per vehicle, above the constant loads' (more unknowns)
        assert b["wagon_bounce_floor_pct_p95"] == pytest.approx(
            field.gaussian_p95(100.0 * floor["bounce"][wagons] / mass))
        assert b["wagon_bounce_floor_pct_p95"] > b["wagon_noise_floor_pct_p95"]
        assert b["goal_wagon_p95"] == pytest.approx(0.5 * b["baseline_wagon_p95"])
        assert b["goal_above_noise_floor"] == (b["goal_wagon_p95"] > b["wagon_noise_floor_pct_p95"])
        below = b["goal_wagon_p95"] <= b["wagon_modal_floor_pct_p95"]
        assert (f"fra-class-5/20/{lc}" in s["goal_below_modal_floor_cases"]) == below
        # the ratios; one site per rail class: no interval over resampled sites
        assert b["wagon_p95_ratio"] == pytest.approx(
            b["best_wagon_p95"] / b["baseline_wagon_p95"])
        assert b["wagon_p95_ratio_noise_floor"] == pytest.approx(
            b["wagon_noise_floor_pct_p95"] / b["baseline_wagon_p95"])
        assert b["wagon_p95_ratio_ci90"] == b["wagon_p95_ratio_noise_floor_ci90"] == [None, None]
    assert s["wagon_p95_ratio_noise_floor_max"] == max(
        b["wagon_p95_ratio_noise_floor"] for b in doc["bounds"].values())
    assert s["table"] == "shipped"
    # cross-validated: the same day as seeds 3 and 4, each fold weighed by the other's table
    both = sites + [[dict(r, site=4) for r in copy.deepcopy(s)] for s in sites]
    field.save_fits(tmp_path / "both.pkl", both, 6.0, "two sites")
    assert field.main(["--fits", str(tmp_path / "both.pkl"), "--cross-validate", "--json"]) == 0
    cv = json.loads(capsys.readouterr().out, parse_constant=_no_bare_nan)
    assert cv["summary"]["table"].startswith("cross-validated")
    assert cv["summary"]["sites_per_case"] == 2
    # the two seeds' passages are the same, so each fold's table is the other's: the
    # figures are those of the day weighed with a table of itself
    table = field.calibrate([r for s in sites for r in s], "itself")
    for site in both:
        field.weigh_site(site, table)
    own = field.summarise([r for s in both for r in s], (20.0,))
    for case, c in own["best"].items():
        assert cv["best"][case]["wagon_mass_error_pct_p95"] == pytest.approx(
            c["wagon_mass_error_pct_p95"])
    assert s["wagon_p95_ratio_max_case"] in doc["best"]
    assert s["train_coverage_2sigma_min"] == min(c["train_coverage_2sigma"]
                                                 for c in doc["best"].values())


@pytest.mark.parametrize("make", ["shimmns", "sgns"])
def test_a_part_loaded_wagon_off_the_middle_keeps_its_mass_and_tare(make):
    """Half the payload, its share on the front bogie as drawn, each bogie's tare its
    own (a centre pivot: a bogie's two axles equal); the traffic's draws in their range."""
    from wim_model import vehicles
    build = getattr(vehicles, make)
    tare = np.asarray(build("empty").axle_loads_n)
    part = np.asarray(build("part").axle_loads_n)
    wagon = field.part_loaded(build, "w", 0.62)
    q = np.asarray(wagon.axle_loads_n)
    payload = part.sum() - tare.sum()
    assert q.sum() == pytest.approx(part.sum(), rel=1e-12)
    assert q[:2].sum() - tare[:2].sum() == pytest.approx(0.62 * payload, rel=1e-12)
    assert q[0] == q[1] and q[2] == q[3]
    shares = [(t.vehicles[k].axle_loads_n[0] * 2 - tare[:2].sum()) / payload
              for t in (field.draw_train(np.random.default_rng(s)) for s in range(40))
              for k in range(1, 4) if t.vehicles[k].vehicle_type == make
              and abs(sum(t.vehicles[k].axle_loads_n) - part.sum()) < 1.0]
    assert shares and all(0.36 <= s <= 0.64 for s in shares)
    assert np.std(shares) > 0.05  # drawn, not all centred
