import math

import pytest

from wim_estimator.alarms import AlarmLimits, evaluate, tonnes_to_n, worst_severity
from wim_estimator.errors import ConfigError
from wim_msgs_py.records import AxleResult, GroupResult, PassageReport

T = 9.80665e3  # N per tonne


def report(axle_t, wheels=None, std_t=0.0):
    """One or two 4-axle wagons (2 bogies of 2 axles) from axle loads in tonnes.

    ``wheels``: per axle (left, right) in tonnes, or None for a one-rail site.
    """
    axles = []
    for i, load in enumerate(axle_t):
        lr = wheels[i] if wheels else (None, None)
        axles.append(AxleResult(
            index=i, vehicle_index=i // 4, bogie_index=i // 2, load_n=load * T, std_n=std_t * T,
            speed_mps=20.0, stamp_ns=0,
            left_n=None if lr[0] is None else lr[0] * T,
            right_n=None if lr[1] is None else lr[1] * T,
        ))

    def group(kind, index, members, vid=""):
        return GroupResult(kind=kind, index=index, vehicle_id=vid, axles=tuple(members),
                           load_n=sum(axles[m].load_n for m in members),
                           std_n=math.sqrt(sum(axles[m].std_n ** 2 for m in members)))

    n = len(axles)
    bogies = tuple(group("bogie", b, (2 * b, 2 * b + 1)) for b in range(n // 2))
    vehicles = tuple(group("vehicle", v, range(4 * v, 4 * v + 4), f"31 80 {v}")
                     for v in range(n // 4))
    return PassageReport(passage_id="p1", site_id="s", start_ns=0, end_ns=1, mode="best",
                         speed_mps=20.0, axles=tuple(axles), bogies=bogies, vehicles=vehicles,
                         train=group("train", 0, range(n)), fit_rms_n=0.0, fit_quality=1.0)


def kinds(alarms, severity=None):
    return sorted((a.kind, a.subject) for a in alarms if severity in (None, a.severity))


def test_defaults_are_the_documented_limits():
    lim = AlarmLimits()
    assert lim.axle_load_n == pytest.approx(22.5 * T)
    assert lim.wagon_gross_n == pytest.approx(90.0 * T)
    assert (lim.bogie_ratio, lim.axle_ratio, lim.lateral_ratio) == (3.0, 1.5, 1.25)
    assert tonnes_to_n(1.0) == pytest.approx(T)


def test_axle_overload_fires_above_the_limit_and_warns_near_it():
    assert evaluate(report([20.0] * 4)) == ()
    warn = evaluate(report([21.4, 20, 20, 20]))  # 95.1% of 22.5 t
    assert kinds(warn) == [("axle_overload", "axle 0")] and warn[0].severity == "warn"
    err = evaluate(report([20, 22.51, 20, 20]))
    assert kinds(err, "error") == [("axle_overload", "axle 1")]
    a = err[0]
    assert a.value == pytest.approx(22.51 * T) and a.limit == pytest.approx(22.5 * T)
    assert a.unit == "N" and a.passage_id == "p1" and "22.51 t" in a.message
    # exactly at the limit: permitted, so a warning only
    assert [x.severity for x in evaluate(report([22.5, 20, 20, 20]))] == ["warn"]


def test_wagon_overload():
    lim = AlarmLimits(axle_load_n=tonnes_to_n(30.0))  # wagon limit alone
    assert evaluate(report([21.0, 21.0, 21.0, 21.0]), lim) == ()  # 84 t: 93% of 90 t
    near = evaluate(report([21.5, 21.5, 21.5, 21.5]), lim)  # 86 t: 95.6%
    assert kinds(near, "warn") == [("wagon_overload", "vehicle 31 80 0")]
    over = evaluate(report([22.6, 22.6, 22.6, 22.6]), lim)  # 90.4 t
    assert kinds(over, "error") == [("wagon_overload", "vehicle 31 80 0")]


def test_longitudinal_imbalance_bogie_to_bogie():
    # bogie loads 15 : 5 = 3.0 (at the limit: warn), 15.3 : 5 > 3 (error), 14 : 5 = 2.8 (none)
    at = evaluate(report([7.5, 7.5, 2.5, 2.5]))
    assert kinds(at) == [("longitudinal_imbalance", "vehicle 31 80 0")]
    assert at[0].severity == "warn" and at[0].value == pytest.approx(3.0)
    over = evaluate(report([7.65, 7.65, 2.5, 2.5]))
    assert kinds(over, "error") == [("longitudinal_imbalance", "vehicle 31 80 0")]
    assert evaluate(report([7.0, 7.0, 2.5, 2.5])) == ()


def test_axle_imbalance_within_a_bogie():
    assert evaluate(report([10.0, 14.0, 12.0, 12.0])) == ()  # 1.4 < 0.95 * 1.5
    warn = evaluate(report([10.0, 14.5, 12.0, 12.0]))  # 1.45
    assert kinds(warn, "warn") == [("axle_imbalance", "bogie 0")]
    err = evaluate(report([12.0, 12.0, 10.0, 15.1]))  # 1.51
    assert kinds(err, "error") == [("axle_imbalance", "bogie 1")]
    assert err[0].unit == "1" and err[0].limit == 1.5


def test_lateral_imbalance_only_when_both_rails_are_instrumented():
    loads = [20.0, 20.0, 20.0, 20.0]
    split = [(10.0, 10.0), (11.2, 8.8), (10.0, 10.0), (8.0, 12.0)]  # 1.27 and 1.5
    both = evaluate(report(loads, wheels=split))
    assert kinds(both, "error") == [("lateral_imbalance", "axle 1"),
                                    ("lateral_imbalance", "axle 3")]
    assert evaluate(report(loads, wheels=[(10.0, None)] * 4)) == ()
    assert evaluate(report(loads)) == ()
    near = evaluate(report(loads, wheels=[(10.9, 9.1)] + [(10.0, 10.0)] * 3))  # 1.198
    assert kinds(near, "warn") == [("lateral_imbalance", "axle 0")]


def test_uncertainty_aware_errors_need_to_be_sure():
    lim = AlarmLimits(uncertainty_k=2.0)
    unsure = evaluate(report([23.0, 20, 20, 20], std_t=0.3), lim)  # 23 - 0.6 < 22.5
    assert [(a.kind, a.severity) for a in unsure] == [("axle_overload", "warn")]
    assert "may exceed" in unsure[0].message
    sure = evaluate(report([23.5, 20, 20, 20], std_t=0.3), lim)  # 23.5 - 0.6 > 22.5
    assert [(a.kind, a.severity) for a in sure] == [("axle_overload", "error")]


def test_a_non_positive_load_makes_an_infinite_ratio():
    alarms = evaluate(report([10.0, 0.0, 10.0, 10.0]))
    bad = [a for a in alarms if a.kind == "axle_imbalance"]
    assert bad[0].severity == "error" and math.isinf(bad[0].value)


def test_limits_from_a_mapping_and_bad_limits():
    lim = AlarmLimits.from_mapping({"axle_load_t": 25.0, "lateral_ratio": 1.3})
    assert lim.axle_load_n == pytest.approx(25.0 * T) and lim.lateral_ratio == 1.3
    with pytest.raises(ConfigError, match=r"alarms\.axle_limit"):
        AlarmLimits.from_mapping({"axle_limit": 1.0})
    with pytest.raises(ConfigError, match=r"alarms\.bogie_ratio"):
        AlarmLimits(bogie_ratio=0.5)
    with pytest.raises(ConfigError, match=r"alarms\.warn_fraction"):
        AlarmLimits(warn_fraction=1.5)


def test_worst_severity():
    assert worst_severity(()) == "ok"
    alarms = evaluate(report([21.4, 22.6, 20, 20]))
    assert worst_severity(alarms) == "error"


def test_a_locomotive_is_not_a_wagon_but_its_axles_are_held_to_the_axle_limit():
    coco = report([31.5] * 4)  # 126 t on this 4-axle stand-in: over 90 t and over 22.5 t/axle
    as_wagon = kinds(evaluate(coco, vehicle_types=("Shimmns",)), "error")
    as_loco = kinds(evaluate(coco, vehicle_types=("loco_coco",)), "error")
    assert ("wagon_overload", "vehicle 31 80 0") in as_wagon
    assert ("wagon_overload", "vehicle 31 80 0") not in as_loco
    assert [k for k, _ in as_loco] == ["axle_overload"] * 4
    # and the types are a parameter
    lim = AlarmLimits.from_mapping({"locomotive_types": ["Shimmns"]})
    assert not any(k == "wagon_overload" for k, _ in
                   kinds(evaluate(coco, lim, vehicle_types=("Shimmns",))))


def test_by_default_an_error_must_be_sure_by_four_standard_errors():
    # the case: 22.51 +- 0.06 t against 22.5 t is not a sure exceedance
    near = evaluate(report([22.51, 20, 20, 20], std_t=0.06))
    assert [(a.kind, a.severity) for a in near] == [("axle_overload", "warn")]
    assert "may exceed" in near[0].message
    sure = evaluate(report([22.75, 20, 20, 20], std_t=0.06))  # 22.75 - 4 * 0.06 > 22.5
    assert [(a.kind, a.severity) for a in sure] == [("axle_overload", "error")]
