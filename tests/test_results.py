"""Report assembly: sums over groups, error propagation, wheels, flags, alarms."""

from dataclasses import replace

import numpy as np
import pytest

from wim_estimator.alarms import tonnes_to_n
from wim_estimator.kinematics import AxleKinematics, train_layout
from wim_estimator.results import PassageMeta, build_report
from wim_estimator.solver import COV_BAND, Solution
from wim_msgs_py.records import VehicleRead

OFFS = (1.62, 3.42, 8.62, 10.42)
READS = [VehicleRead(0, f"w{k}", "shimmns", k, 12.04, OFFS, 20.0) for k in range(2)]
LAYOUT = train_layout(READS)
KIN = AxleKinematics(t0_ns=10**9, x0_m=-30.0, v0_mps=20.0, accel_mps2=0.0,
                     offsets_m=LAYOUT.offsets_m, offsets_source="rfid", section_x_m=2.7)
META = PassageMeta("p1", "site", 0, 5 * 10**9, "best")


def solution(wheel_t, std_n=300.0, rho=0.0, dropped=()):
    n = len(wheel_t)
    band = np.zeros((n, 2 * COV_BAND + 1))
    band[:, COV_BAND] = std_n**2
    band[:-1, COV_BAND + 1] = rho * std_n**2  # covariance with the next axle
    band[1:, COV_BAND - 1] = rho * std_n**2
    var_sum = n * std_n**2 + 2 * (n - 1) * rho * std_n**2
    return Solution(
        loads_n=np.array([tonnes_to_n(t) for t in wheel_t]), std_n=np.full(n, std_n),
        cov_band=band, train_std_n=float(np.sqrt(var_sum)), offsets=np.zeros(10),
        noise=np.ones(10), channel_used=~np.isin(np.arange(10), dropped), fit_rms=100.0,
        quality=1.0, flags=tuple(f"channel_dropped:{j}" for j in dropped))


WHEEL_T = [11.0, 11.0, 10.5, 10.5, 4.75, 6.5, 8.25, 8.5]


def test_one_rail_doubles_wheels_and_sums_groups():
    rep = build_report(META, {"left": solution(WHEEL_T)}, KIN, LAYOUT)
    assert [a.load_t for a in rep.axles] == pytest.approx([2 * w for w in WHEEL_T])
    assert [v.vehicle_id for v in rep.vehicles] == ["w0", "w1"]
    assert rep.vehicles[0].load_n == pytest.approx(sum(a.load_n for a in rep.axles[:4]))
    assert rep.train.load_n == pytest.approx(sum(a.load_n for a in rep.axles))
    assert len(rep.bogies) == 4 and rep.bogies[1].axles == (2, 3)
    assert "one_rail" in rep.flags
    assert all(a.left_n is None for a in rep.axles)
    # independent axles: std of a sum of 4 doubled wheels = 2 * 300 * sqrt(4)
    assert rep.vehicles[0].std_n == pytest.approx(2 * 300.0 * 2.0)


def test_correlations_enter_group_errors():
    rep = build_report(META, {"left": solution(WHEEL_T, rho=-0.5)}, KIN, LAYOUT)
    # bogie of 2 axles with correlation -0.5: var = 2 s^2 (1 - 0.5), doubled wheel
    assert rep.bogies[0].std_n == pytest.approx(2 * 300.0 * np.sqrt(2 * 0.5))
    assert rep.train.std_n == pytest.approx(2 * np.sqrt(8 * 300.0**2 - 7 * 300.0**2))


def test_two_rails_sum_wheels_and_report_them():
    left = solution(WHEEL_T)
    right = solution([w * 0.8 for w in WHEEL_T], std_n=400.0)
    rep = build_report(META, {"left": left, "right": right}, KIN, LAYOUT)
    a = rep.axles[0]
    assert a.load_t == pytest.approx(11.0 * 1.8)
    assert a.left_n == pytest.approx(tonnes_to_n(11.0))
    assert a.std_n == pytest.approx(500.0)
    assert "one_rail" not in rep.flags


def test_poor_fit_is_the_share_of_the_signal_the_model_leaves():
    """`poor_fit` from the model error, whatever the noise: quiet cells on a sound
    bouncing train (chi^2/dof 40, 2 % unexplained) are not flagged, a fault under the
    seed's noise (chi^2/dof 1.3, 30 % unexplained) is; without a model error (``paper``)
    the fit quality decides."""

    def flagged(quality: float, model_error: float) -> bool:
        sol = replace(solution(WHEEL_T), quality=quality, model_error=model_error)
        return "poor_fit" in build_report(META, {"left": sol}, KIN, LAYOUT).flags

    assert not flagged(40.0, 0.02) and flagged(1.3, 0.30)
    assert flagged(40.0, 0.11) and not flagged(1.0, 0.09)
    assert flagged(6.0, float("nan")) and not flagged(1.0, float("nan"))
    # both rails: the worse one
    left = replace(solution(WHEEL_T), model_error=0.01)
    right = replace(solution(WHEEL_T), model_error=0.2)
    assert "poor_fit" in build_report(META, {"left": left, "right": right}, KIN, LAYOUT).flags


def test_flags_and_alarms():
    heavy = [12.0, 12.0, 10.5, 10.5, 4.75, 6.5, 8.25, 8.5]  # 24 t axles
    rep = build_report(META, {"left": solution(heavy, std_n=3e3, dropped=(4,))},
                       KIN, LAYOUT)
    assert "channel_dropped:left:4" in rep.flags
    assert "high_std" in rep.axles[4].flags  # 6 kN on a 93 kN axle
    kinds = {(al.kind, al.subject) for al in rep.alarms}
    assert ("axle_overload", "axle 0") in kinds
    stamp = rep.axles[0].stamp_ns
    # axle 0 (1.62 m behind the front at -30 m) reaches the section middle 2.7 m
    assert stamp == pytest.approx(10**9 + (2.7 + 30.0 + 1.62) / 20.0 * 1e9, abs=1)
