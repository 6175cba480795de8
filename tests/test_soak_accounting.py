"""The soak's accounting (`wim_estimator.bench.soak.account`): each train the simulator
sent matched with the reports that overlap it, and every figure of the goal counted by
hand on a made-up day: a train weighed right, one weighed wrong with no flag, one
reported twice, one not weighed with its reason, one never reported, a phantom."""

from __future__ import annotations

import dataclasses

from wim_estimator.bench.soak import account
from wim_fleet.traffic import make_fleet, site_traffic
from wim_msgs_py.jsoncodec import from_json
from wim_msgs_py.records import AxleTruth, PassageReport, TrainTruth

S = 10**9
AXLE_N = 200_000.0
TEMPLATE = from_json(PassageReport, site_traffic("s", 1, make_fleet(3, seed=1), seed=1)[0][0])


def truth(i: int) -> TrainTruth:
    """Train i: four axles of 200 kN passing x = 0 from 100 * i s, at 20 m/s."""
    t0 = 100 * i * S
    axles = tuple(AxleTruth(index=k, vehicle_index=0, offset_m=2.0 * k, load_n=AXLE_N,
                            left_n=AXLE_N / 2, right_n=AXLE_N / 2, stamp_ns=t0 + k * S // 10)
                  for k in range(4))
    return TrainTruth(train_id=f"t{i}", site_id="s", stamp_ns=t0, speed_mps=20.0,
                      accel_mps2=0.0, vehicle_ids=("v",), axles=axles)


def report(pid: str, i: float, mass_n: float = 4 * AXLE_N, *, status: str = "weighed",
           reason: str = "", flags: tuple[str, ...] = ()) -> PassageReport:
    """A report whose window is train i's passing, with this train mass (std 1 kN)."""
    t0 = round(100 * i * S)
    train = dataclasses.replace(TEMPLATE.train, load_n=mass_n, std_n=1000.0)
    return dataclasses.replace(TEMPLATE, passage_id=pid, start_ns=t0 - S, end_ns=t0 + S,
                               train=train, status=status, reason=reason, flags=flags)


def test_every_figure_counted_as_by_hand():
    truths = [truth(i) for i in range(5)]
    reports = [
        report("p0", 0),                                   # right: z = 0
        report("p1", 1, 4 * AXLE_N + 6000.0),              # 6 standard errors off, no flag
        report("p2a", 2, status="not_weighed", reason="stopped_over_section"),
        report("p2b", 2.001, status="not_weighed", reason="started_mid_train"),
        report("p3", 3, status="not_weighed", reason="data_gap"),
        report("px", 7.5),                                 # no train there
    ]                                                      # t4: never reported
    out = account(truths, reports)
    assert (out["trains"], out["reported"], out["lost"], out["phantoms"]) == (5, 4, 1, 1)
    assert (out["weighed"], out["not_weighed_with_reason"], out["doubled"]) == (2, 2, 1)
    assert out["lost_trains"] == ["t4"]
    assert [w["train"] for w in out["wrong_silently_trains"]] == ["t1"]
    assert out["wrong_silently_trains"][0]["z"] == 6.0
    assert out["reasons"] == {"stopped_over_section": 1, "started_mid_train": 1,
                              "data_gap": 1}
    assert [(d["train"], [r[0] for r in d["reports"]]) for d in out["doubled_trains"]] == [
        ("t2", ["p2a", "p2b"])]
    assert [d["train"] for d in out["not_weighed_trains"]] == ["t2", "t3"]


def test_a_flagged_train_off_by_much_is_not_silent():
    out = account([truth(0)], [report("p0", 0, 4 * AXLE_N + 9000.0, flags=("samples_missing",))])
    assert out["wrong_silently"] == 0 and out["weighed"] == 1
