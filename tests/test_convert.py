import dataclasses
import json
import math
import sys

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import String

from wim_msgs_py import convert as cv
from wim_msgs_py.errors import RecordError
from wim_msgs_py.jsoncodec import from_json, to_json
from wim_msgs_py.records import (
    Alarm,
    AxleDetection,
    AxleResult,
    AxleTruth,
    ChannelInfo,
    FilterSpec,
    GroupResult,
    HealthStatus,
    PassageReport,
    SampleBlock,
    SensorDynamics,
    SiteInfo,
    TrainTruth,
    VehicleRead,
    WheelResult,
)

CHANNELS = tuple(f"lc_l_{i:02d}" for i in range(10))
STAMP_NS = 1_765_000_000_123_456_789  # ns since the epoch, beyond 2**53: must stay exact
RNG = np.random.default_rng(20261213)


def cdr(msg):
    """The message after a trip through its real CDR bytes."""
    return deserialize_message(serialize_message(msg), type(msg))


def random_block(n_samples=1000, rate_hz=1000.0, nan_payloads=True):
    data = RNG.normal(0.0, 40e3, (len(CHANNELS), n_samples))
    if nan_payloads:
        # NaNs with distinct payload bits: the bytes must travel untouched.
        bits = data.view(np.uint64)
        bits[3, 17] = 0x7FF8_0000_0000_0ABC
        bits[7, 500] = 0xFFF0_0000_0000_0001  # signalling NaN, sign set
        data[0, 0] = -0.0
        data[9, -1] = np.inf
    return SampleBlock(stamp_ns=STAMP_NS, rate_hz=rate_hz, channels=CHANNELS, data=data)


def site():
    gauge = ChannelInfo("sg_b_00", 2.7, rail="right", kind="bending_strain", unit="1", range=1e-3)
    chans = (*(ChannelInfo(n, 0.6 * i) for i, n in enumerate(CHANNELS)), gauge)
    return SiteInfo(
        site_id="km_12_3",
        channels=chans,
        sample_rate_hz=1000.0,
        sensor=SensorDynamics(bandwidth_hz=None, zeta=0.7),
        counter_heads_x_m={"entry": -12.5, "exit": 17.9},
        rfid_x_m=-30.0,
        track_preset="paper",
    )


def vehicle():
    return VehicleRead(
        stamp_ns=STAMP_NS, vehicle_id="31 80 4666 123-4", vehicle_type="Shimmns", position=1,
        length_m=12.04, axle_offsets_m=(1.62, 3.42, 8.62, 10.42), speed_mps=1 / 3 * 60,
    )


def alarm(kind="axle_overload", severity="error", value=230e3 + 1 / 7):
    return Alarm(kind, severity, "axle 5", value, 225e3, "N", "axle above limit", "p-0007")


def report():
    axles = tuple(
        AxleResult(
            index=i, vehicle_index=i // 4, bogie_index=i // 2,
            load_n=float(RNG.uniform(9e4, 2.2e5)),
            std_n=float(RNG.uniform(1e3, 5e3)), speed_mps=20.0 + i * 1e-3,
            stamp_ns=STAMP_NS + i * 90_000_000, left_n=None if i % 2 else float(RNG.normal(1e5, 1)),
            right_n=None if i % 2 else 1e5 / 3, flags=("low_confidence",) if i == 4 else (),
        )
        for i in range(8)
    )
    bogies = tuple(
        GroupResult("bogie", b, "", (2 * b, 2 * b + 1), axles[2 * b].load_n * 2, 2e3)
        for b in range(4)
    )
    vehicles = (
        GroupResult("vehicle", 0, "31 80 4666 123-4", (0, 1, 2, 3), 8.4e5, math.nan),
        GroupResult("vehicle", 1, "31 80 4666 124-2", (4, 5, 6, 7), 5.5e5, math.inf),
    )
    train = GroupResult("train", 0, "", tuple(range(8)), 1.39e6, 7e3)
    return PassageReport(
        passage_id="p-0007", site_id="km_12_3", start_ns=STAMP_NS, end_ns=STAMP_NS + 2_000_000_000,
        mode="best", speed_mps=20.0, axles=axles, bogies=bogies, vehicles=vehicles, train=train,
        fit_rms_n=1234.5, fit_quality=-math.inf, flags=("wheel_flat_suspected",),
        alarms=(alarm(), alarm("lateral_imbalance", "warn", 1.31)),
        impact_status="measured", wheels=wheels(),
    )


def wheels():
    """A flat, a round and a not-read wheel (NaN where the contract says)."""
    nan = math.nan
    return (
        WheelResult(2, 0, "31 80 4666 123-4", 2, "left", "flat", 301e3 + 1 / 3, 1.05e5,
                    (301e3 + 1 / 3) / 1.05e5, 3, 2.8903, 0.0512, 0.0061, 0.93),
        WheelResult(2, 0, "31 80 4666 123-4", 2, "right", "round", 1.2e5, 1.05e5, 1.2e5 / 1.05e5,
                    0, nan, nan, nan, 0.93),
        WheelResult(5, 1, "31 80 4666 124-2", 1, "left", "not_read", nan, 7e4, nan, 0, nan, nan,
                    nan, 0.0),
    )


def truth():
    return TrainTruth(
        train_id="paper-8#3", site_id="km_12_3", stamp_ns=STAMP_NS, speed_mps=20.0,
        accel_mps2=-0.05, vehicle_ids=("a", "b"),
        axles=tuple(
            AxleTruth(i, i // 4, 1.62 + i, 21.0 * 9806.65, 10.5 * 9806.65, 10.5 * 9806.65,
                      STAMP_NS + i, flat_left_m=0.05 if i == 2 else 0.0)
            for i in range(8)
        ),
    )


def filter_spec():
    return FilterSpec(lowpass_hz=45.0, lowpass_order=4, notch_hz=(50.0, 16.7), notch_q=30.0)


# ---- round trips: record -> msg -> CDR bytes -> msg -> record ----------------------------

DOCUMENTS = [
    (vehicle, cv.vehicle_to_msg, cv.vehicle_from_msg),
    (site, cv.site_to_msg, cv.site_from_msg),
    (report, cv.report_to_msg, cv.report_from_msg),
    (truth, cv.truth_to_msg, cv.truth_from_msg),
    (filter_spec, cv.filter_to_msg, cv.filter_from_msg),
]


@pytest.mark.parametrize(("make", "to_msg", "from_msg"), DOCUMENTS, ids=lambda x: x.__name__)
def test_documents_round_trip_exactly_through_cdr(make, to_msg, from_msg):
    rec = make()
    back = from_msg(cdr(to_msg(rec)))
    assert type(back) is type(rec)
    if make is report:  # holds NaN, which never compares equal: compare the documents
        assert to_json(back) == to_json(rec)
    else:
        assert back == rec


def test_report_json_is_strict_json_with_exact_values():
    rec = report()
    doc = json.loads(cv.report_to_msg(rec).data)  # the stdlib parser: strict JSON text
    assert doc["schema"] == "wim/passage_report/3"
    assert doc["vehicles"][0]["std_n"] == "NaN" and doc["fit_quality"] == "-Infinity"
    assert doc["axles"][1]["left_n"] is None
    assert doc["start_ns"] == STAMP_NS  # no float rounding of 64-bit stamps
    back = cv.report_from_msg(cv.report_to_msg(rec))
    assert [a.load_n for a in back.axles] == [a.load_n for a in rec.axles]
    assert math.isnan(back.vehicles[0].std_n) and back.fit_quality == -math.inf


def test_numpy_scalars_from_the_cores_encode_as_plain_json():
    rec = vehicle()
    rec = VehicleRead(
        np.int64(rec.stamp_ns), rec.vehicle_id, rec.vehicle_type, np.int64(1), np.float64(12.04),
        rec.axle_offsets_m, np.float64(rec.speed_mps),
    )
    assert cv.vehicle_from_msg(cdr(cv.vehicle_to_msg(rec))) == vehicle()


def test_detection_round_trip_through_cdr():
    det = AxleDetection(stamp_ns=STAMP_NS, head="entry", axle_index=17)
    msg = cv.detection_to_msg(det)
    assert (msg.header.frame_id, msg.source) == ("entry", "17")
    assert cv.detection_from_msg(cdr(msg), heads={"entry", "exit"}) == det


def test_alarms_round_trip_through_cdr_and_read_as_diagnostics():
    alarms = (alarm(), alarm("lateral_imbalance", "warn", 1.31), alarm("axle_imbalance", "ok"),
              alarm("wheel_flat", "error", math.nan))
    msg = cdr(cv.alarms_to_msg(alarms, site_id="km_12_3", stamp_ns=STAMP_NS))
    st = msg.status[0]
    assert st.level == DiagnosticStatus.ERROR and st.name == "wim/km_12_3/axle_overload"
    assert msg.status[1].level == DiagnosticStatus.WARN
    assert [kv.key for kv in st.values] == ["value", "limit", "unit", "subject", "passage_id"]
    assert cv.stamp_from_msg(msg.header.stamp) == STAMP_NS
    back = cv.alarms_from_msg(msg, site_id="km_12_3")
    assert back[:3] == alarms[:3] and back[0].value == 230e3 + 1 / 7
    assert math.isnan(back[3].value) and back[3].kind == "wheel_flat"


def test_health_round_trip_through_cdr():
    statuses = (
        HealthStatus("wim/km_12_3/conditioning/lc_l_03", "warn", "stuck", "lc_l_03",
                     (("stuck_samples", "400"), ("nan_samples", "0"))),
        HealthStatus("wim/km_12_3/estimator", "stale", "no data"),
    )
    msg = cdr(cv.health_to_msg(statuses, STAMP_NS))
    assert msg.status[1].level == DiagnosticStatus.STALE
    assert cv.health_from_msg(msg) == statuses


def test_clock_and_stamps_round_trip_through_cdr():
    assert cv.clock_from_msg(cdr(cv.clock_to_msg(STAMP_NS))) == STAMP_NS
    assert cv.stamp_from_msg(cv.stamp_to_msg(999_999_999)) == 999_999_999
    with pytest.raises(RecordError, match="outside"):
        cv.stamp_to_msg(-1)


# ---- sample blocks --------------------------------------------------------------------------


def test_block_10x1000_round_trips_bit_exact_through_cdr():
    block = random_block()
    msg = cdr(cv.block_to_msg(block))
    back = cv.block_from_msg(msg, channels=CHANNELS, rate_hz=1000.0)
    assert back == block
    assert back.stamp_ns == STAMP_NS and back.rate_hz == 1000.0 and back.channels == CHANNELS
    # Every bit (NaN payloads, -0.0) survives.
    np.testing.assert_array_equal(back.data.view(np.uint64), block.data.view(np.uint64))


def test_block_layout_read_independently_of_the_reader():
    block = random_block(n_samples=250, rate_hz=2000.0, nan_payloads=False)
    msg = cv.block_to_msg(block)
    assert (msg.height, msg.width, msg.is_bigendian, msg.header.frame_id) == (1, 250, False,
                                                                             "wim_site")
    assert [f.name for f in msg.fields] == ["t", *CHANNELS]
    assert {(f.datatype, f.count) for f in msg.fields} == {(PointField.FLOAT64, 1)}
    assert [f.offset for f in msg.fields] == list(range(0, 88, 8))
    assert msg.point_step == 88 and msg.row_step == 88 * 250
    rows = np.frombuffer(bytes(msg.data), dtype=">f8").byteswap().reshape(250, 11)  # by hand
    np.testing.assert_allclose(rows[:, 0] * 2000.0, np.arange(250), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(rows[:, 1:].T, block.data)
    assert msg.is_dense
    assert not cv.block_to_msg(random_block()).is_dense


def _python_lines_run(fn):
    count = 0

    def tracer(frame, event, arg):
        nonlocal count
        if event == "line":
            count += 1
        return tracer

    sys.settrace(tracer)
    try:
        fn()
    finally:
        sys.settrace(None)
    return count


def test_block_conversion_runs_no_python_code_per_sample():
    def both_ways(n):
        block = random_block(n_samples=n, nan_payloads=False)
        return lambda: cv.block_from_msg(cv.block_to_msg(block), channels=CHANNELS)

    both_ways(7)()  # warm caches
    assert _python_lines_run(both_ways(10)) == _python_lines_run(both_ways(10_000))


def test_every_rate_of_15_significant_digits_comes_back_exactly():
    decimals = [float(f"{r:.15g}") for r in (1000 / 3, 1e6 / 7, 2 / 3, 1 / 9, 1024.5, 49.000001)]
    rates = [*map(float, range(1, 50_001)), *(k / 10 for k in range(1, 10_001)), *decimals]
    assert [cv.rate_from_period(1.0 / r) for r in rates] == rates
    for rate_hz in (49.0, 93.0, 0.5, *decimals):  # 49 and 93: 1 / (1 / r) != r
        block = SampleBlock(stamp_ns=5, rate_hz=rate_hz, channels=("a",), data=np.zeros((1, 3)))
        assert cv.block_from_msg(cdr(cv.block_to_msg(block))).rate_hz == rate_hz


def test_rate_that_cannot_travel_exactly_is_refused_by_the_writer():
    block = SampleBlock(stamp_ns=5, rate_hz=1000 / 21, channels=("a",), data=np.zeros((1, 3)))
    assert 1.0 / (1.0 / block.rate_hz) != block.rate_hz  # the case 1/t[1] alone would lose
    with pytest.raises(RecordError, match=r"block.rate_hz: .*15 significant digits"):
        cv.block_to_msg(block)


def test_one_sample_block_takes_its_rate_from_the_reader():
    block = random_block(n_samples=1, nan_payloads=False)
    msg = cdr(cv.block_to_msg(block))
    assert cv.block_from_msg(msg, rate_hz=1000.0) == block
    with pytest.raises(RecordError, match=r"block.t: a 1-sample block does not carry its rate"):
        cv.block_from_msg(msg)


def test_missing_blocks_show_as_a_time_gap_without_sequence_numbers():
    # A 1024 Hz stream cut into 100-sample blocks: stamps rounded to the ns.
    rate_hz, n, start_ns = 1024.0, 100, 7_000_000_000

    def block(k):
        stamp_ns = start_ns + round(k * n * 1e9 / rate_hz)
        return cv.block_from_msg(cdr(cv.block_to_msg(
            SampleBlock(stamp_ns=stamp_ns, rate_hz=rate_hz, channels=("a",), data=np.ones((1, n)))
        )))

    assert [block(k + 1).gap_samples(block(k)) for k in range(7)] == [0] * 7
    assert block(5).gap_samples(block(2)) == 2 * n  # blocks 3 and 4 lost
    assert block(2).gap_samples(block(2)) == -n  # a repeat overlaps


def test_channels_in_another_order_are_put_in_the_expected_order():
    block = random_block(n_samples=20, nan_payloads=False)
    site_order = CHANNELS[::-1]
    back = cv.block_from_msg(cv.block_to_msg(block), channels=site_order)
    assert back.channels == site_order
    np.testing.assert_array_equal(back.data, block.data[::-1])


def _block_msg():
    return cv.block_to_msg(random_block(n_samples=50, nan_payloads=False))


def _set_field(i, **kw):
    def edit(m):
        for k, v in kw.items():
            setattr(m.fields[i], k, v)
    return edit


def _set_t(k, value):
    def edit(m):
        rows = np.frombuffer(m.data, dtype="<f8").reshape(m.width, -1).copy()
        rows[k, 0] = value
        m.data = rows.tobytes()
    return edit


def _float32_channel(m):
    m.fields[3].datatype = PointField.FLOAT32


BAD_BLOCKS = [
    ("float32", _float32_channel, {}, r"block.fields\[3\].datatype: must be FLOAT64"),
    ("count", _set_field(2, count=3), {}, r"block.fields\[2\].count"),
    ("offset", _set_field(4, offset=40), {}, r"block.fields\[4\].offset: must be 32"),
    ("no t", _set_field(0, name="time"), {}, r"block.fields\[0\].name: must be 't'"),
    ("dup", _set_field(2, name="lc_l_00"), {}, r"block.fields: channel names must be unique"),
    ("big endian", lambda m: setattr(m, "is_bigendian", True), {}, "block.is_bigendian"),
    ("height", lambda m: setattr(m, "height", 2), {}, "block.height"),
    ("point_step", lambda m: setattr(m, "point_step", 96), {}, "block.point_step: must be 88"),
    ("row_step", lambda m: setattr(m, "row_step", 88), {}, "block.row_step"),
    ("short data", lambda m: setattr(m, "data", bytes(m.data)[:-8]), {}, "block.data: must hold"),
    ("frame", lambda m: setattr(m.header, "frame_id", "map"), {}, "block.header.frame_id"),
    ("nanosec", lambda m: setattr(m.header.stamp, "nanosec", 1_000_000_000), {},
     r"block.header.stamp.nanosec: must be < 1e9"),
    ("t0", _set_t(0, 1e-3), {}, r"block.t: t\[0\] must be 0"),
    ("jitter", _set_t(30, 0.0301), {}, r"block.t: not uniform at 1000.0 Hz: t\[30\]"),
    ("nan t", _set_t(40, math.nan), {}, r"block.t: not uniform .* t\[40\]"),
    ("zero period", _set_t(1, 0.0), {}, r"block.t: t\[1\] must be a period > 0"),
    ("missing channel", lambda m: None, {"channels": (*CHANNELS[:9], "lc_r_00")},
     r"block.fields: channels do not fit the site: missing \['lc_r_00'\], "
     r"unexpected \['lc_l_09'\]"),
    ("fewer channels", lambda m: None, {"channels": CHANNELS[:9]}, r"unexpected \['lc_l_09'\]"),
    ("rate", lambda m: None, {"rate_hz": 2000.0}, r"block.rate_hz: is 1000.0 Hz, expected 2000.0"),
]


@pytest.mark.parametrize(("edit", "kwargs", "reason"), [b[1:] for b in BAD_BLOCKS],
                         ids=[b[0] for b in BAD_BLOCKS])
def test_bad_blocks_are_rejected_with_the_reason(edit, kwargs, reason):
    msg = _block_msg()
    edit(msg)
    with pytest.raises(RecordError, match=reason):
        cv.block_from_msg(msg, **kwargs)


def test_writer_refuses_a_channel_named_like_the_time_field():
    block = SampleBlock(stamp_ns=0, rate_hz=10.0, channels=("t",), data=np.zeros((1, 2)))
    with pytest.raises(RecordError, match=r"block.channels"):
        cv.block_to_msg(block)


# ---- bad documents, detections, alarms ---------------------------------------------------------


def _edited(make, edit):
    doc = json.loads(to_json(make()))
    edit(doc)
    return String(data=json.dumps(doc))


@pytest.mark.parametrize(
    ("text", "reason"),
    [('{"schema": "wim/vehicle_read/1",', "vehicle_read: invalid JSON"),
     ("[]", "vehicle_read: must be a JSON object, got list")],
)
def test_text_that_is_no_json_object_is_rejected(text, reason):
    with pytest.raises(RecordError, match=reason):
        cv.vehicle_from_msg(String(data=text))


BAD_DOCS = [
    ("schema v2", vehicle, lambda d: d.update(schema="wim/vehicle_read/2"),
     r"vehicle_read.schema: expected one of \['wim/vehicle_read/1'\], got 'wim/vehicle_read/2'"),
    ("no schema", site, lambda d: d.pop("schema"), r"site_info.schema: expected"),
    ("missing", vehicle, lambda d: d.pop("speed_mps"),
     r"vehicle_read: missing keys \['speed_mps'\]"),
    ("extra", vehicle, lambda d: d.update(colour="red"),
     r"vehicle_read: unexpected keys \['colour'\]"),
    ("str for float", report, lambda d: d["axles"][3].update(load_n="heavy"),
     r"passage_report.axles\[3\].load_n: must be a number"),
    ("float for int", report, lambda d: d.update(start_ns=1.5e18),
     r"passage_report.start_ns: must be an integer"),
    ("bool for int", truth, lambda d: d["axles"][0].update(index=True),
     r"train_truth.axles\[0\].index: must be an integer"),
    ("nested missing", site, lambda d: d["channels"][2].pop("x_m"),
     r"site_info.channels\[2\]: missing keys \['x_m'\]"),
    ("null not optional", site, lambda d: d["sensor"].update(zeta=None),
     r"site_info.sensor.zeta: must be a number"),
    ("dict value", site, lambda d: d["counter_heads_x_m"].update(exit="far"),
     r"site_info.counter_heads_x_m.exit: must be a number"),
    ("record rule", vehicle, lambda d: d.update(axle_offsets_m=[3.0, 1.0]),
     r"vehicle_read: vehicle .*axle_offsets_m: must increase"),
    ("filter rule", filter_spec, lambda d: d.update(lowpass_order=13),
     r"filter_spec: filter.lowpass_order: must be 1..12"),
    ("tuple of str", report, lambda d: d.update(flags="x"),
     r"passage_report.flags: must be an array"),
]


@pytest.mark.parametrize(("make", "edit", "reason"), [b[1:] for b in BAD_DOCS],
                         ids=[b[0] for b in BAD_DOCS])
def test_bad_documents_are_rejected_with_the_field_path(make, edit, reason):
    with pytest.raises(RecordError, match=reason):
        cv.document_from_msg(_edited(make, edit), type(make()))


def test_bare_nan_token_is_not_json():
    text = to_json(vehicle()).replace('"speed_mps":20.0', '"speed_mps":NaN')
    with pytest.raises(RecordError, match=r"vehicle_read: invalid JSON: .*bare NaN"):
        from_json(VehicleRead, text)


def test_writer_refuses_a_wrongly_typed_record():
    bad = GroupResult("train", 0, "", (0, 1), "1.0e6", 1.0)  # a string where a float belongs
    rep = report()
    rep = PassageReport(**{**rep.__dict__, "train": bad})
    with pytest.raises(RecordError, match=r"passage_report.train.load_n: must be a number"):
        cv.report_to_msg(rep)


def _detection_msg():
    return cv.detection_to_msg(AxleDetection(stamp_ns=STAMP_NS, head="entry", axle_index=3))


@pytest.mark.parametrize("source", ["03", "-1", "x", "", " 3"])
def test_detection_with_bad_axle_index_is_rejected(source):
    msg = _detection_msg()
    msg.source = source
    with pytest.raises(RecordError, match=r"detection.source: must be a decimal axle index"):
        cv.detection_from_msg(msg)


def test_detection_with_other_time_or_unknown_head_is_rejected():
    msg = _detection_msg()
    msg.time_ref.nanosec += 1
    with pytest.raises(RecordError, match=r"detection.time_ref: must equal header.stamp"):
        cv.detection_from_msg(msg)
    with pytest.raises(RecordError, match=r"detection.header.frame_id: 'entry' is not a head"):
        cv.detection_from_msg(_detection_msg(), heads=("exit",))


def _alarm_msg():
    return cv.alarms_to_msg([alarm()], site_id="km_12_3", stamp_ns=STAMP_NS)


def _set_value(key, value):
    def edit(st):
        for kv in st.values:
            if kv.key == key:
                kv.value = value
    return edit


BAD_ALARMS = [
    ("name", lambda st: setattr(st, "name", "axle_overload"), r"alarms.status\[0\].name: must be"),
    ("hardware", lambda st: setattr(st, "hardware_id", "x"), r"alarms.status\[0\].hardware_id"),
    ("stale", lambda st: setattr(st, "level", DiagnosticStatus.STALE), "not STALE"),
    ("level", lambda st: setattr(st, "level", b"\x07"), r"alarms.status\[0\].level: must be 0..3"),
    ("keys", lambda st: st.values.pop(), r"alarms.status\[0\].values: keys must be"),
    ("extra key", lambda st: st.values.append(KeyValue(key="x", value="1")), "keys must be"),
    ("number", _set_value("value", "1_000"), r"alarms.status\[0\].values.value: must be a decimal"),
    ("spaces", _set_value("limit", " 5"), r"values.limit: must be a decimal"),
]


@pytest.mark.parametrize(("edit", "reason"), [b[1:] for b in BAD_ALARMS],
                         ids=[b[0] for b in BAD_ALARMS])
def test_bad_alarms_are_rejected_with_the_reason(edit, reason):
    msg = _alarm_msg()
    edit(msg.status[0])
    with pytest.raises(RecordError, match=reason):
        cv.alarms_from_msg(msg)


def test_alarm_of_another_site_and_bad_site_ids_are_rejected():
    with pytest.raises(RecordError, match="is for site 'km_12_3', expected 'km_99'"):
        cv.alarms_from_msg(_alarm_msg(), site_id="km_99")
    with pytest.raises(RecordError, match="site_id: must be non-empty without '/'"):
        cv.alarms_to_msg([alarm()], site_id="a/b", stamp_ns=0)


# ---- another library, from docs/interfaces.md alone ----------------------------------------


def test_block_written_by_rosbags_from_the_doc_reads_back():
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    n, rate_hz = 40, 2500.0
    data = RNG.normal(size=(3, n))
    rows = np.column_stack([np.arange(n) * (1.0 / rate_hz), data.T]).astype("<f8")
    names = ["t", "lc_l_00", "lc_l_01", "lc_r_00"]
    foreign = T["sensor_msgs/msg/PointCloud2"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=1_765_000_000, nanosec=42),
            frame_id="wim_site",
        ),
        height=1, width=n,
        fields=[T["sensor_msgs/msg/PointField"](name=nm, offset=8 * i, datatype=8, count=1)
                for i, nm in enumerate(names)],
        is_bigendian=False, point_step=32, row_step=32 * n,
        data=np.frombuffer(rows.tobytes(), dtype=np.uint8), is_dense=True,
    )
    raw = ts.serialize_cdr(foreign, "sensor_msgs/msg/PointCloud2")
    msg = deserialize_message(bytes(raw), PointCloud2)
    block = cv.block_from_msg(msg, channels=names[1:])
    assert block.stamp_ns == 1_765_000_000_000_000_042 and block.rate_hz == rate_hz
    np.testing.assert_array_equal(block.data, data)


def test_our_messages_decode_with_rosbags_as_the_doc_says():
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    block = random_block(n_samples=30, nan_payloads=False)
    raw = serialize_message(cv.block_to_msg(block))
    pc = ts.deserialize_cdr(raw, "sensor_msgs/msg/PointCloud2")
    rows = np.frombuffer(pc.data.tobytes(), dtype="<f8").reshape(pc.width, len(pc.fields))
    np.testing.assert_array_equal(rows[:, 1:].T, block.data)
    assert 1.0 / rows[1, 0] == block.rate_hz
    st = ts.deserialize_cdr(serialize_message(cv.report_to_msg(report())), "std_msgs/msg/String")
    assert json.loads(st.data)["schema"] == "wim/passage_report/3"
    det = ts.deserialize_cdr(
        serialize_message(cv.detection_to_msg(AxleDetection(STAMP_NS, "exit", 4))),
        "sensor_msgs/msg/TimeReference",
    )
    assert (det.header.frame_id, det.source, det.time_ref.nanosec) == ("exit", "4", 123456789)


def test_a_block_longer_than_the_limit_is_refused_before_its_payload_is_read():
    block = SampleBlock(stamp_ns=0, rate_hz=1000.0, channels=("a", "b"),
                        data=np.zeros((2, 500)))
    msg = cdr(cv.block_to_msg(block))
    assert cv.block_from_msg(msg, rate_hz=1000.0, max_samples=500).n_samples == 500
    with pytest.raises(RecordError, match=r"block\.width"):
        cv.block_from_msg(msg, rate_hz=1000.0, max_samples=499)


# ---- the per-wheel results (wim/passage_report/3) ------------------------------------------

@pytest.mark.parametrize(("change", "field"), [
    ({"wheel_class": "squashed"}, r"wheels\[0\]: wheel 2/left\.wheel_class"),
    ({"rail": "middle"}, r"wheel 2/middle\.rail"),
    ({"coverage": 1.5}, r"\.coverage"),
    ({"axle_index": 8}, r"wheels\[0\]\.axle_index: must index axles"),
    ({"vehicle_index": 1}, r"wheels\[0\]\.vehicle_index: must be its axle's, 0"),
    ({"peak_force_n": "NaN"}, r"a read wheel needs a finite peak"),
    ({"wheel_class": "round"}, r"flat_length_m: must be NaN unless the wheel is flat"),
    ({"flat_length_std_m": -1.0}, r"flat_length_std_m: must be NaN or finite >= 0"),
    ({"rail": "right"}, r"wheels\[1\]: repeats the wheel 2 right"),
])
def test_a_wheel_that_breaks_the_contract_is_refused_with_its_path(change, field):
    doc = json.loads(to_json(report()))
    doc["wheels"][0] = {**doc["wheels"][0], **change}
    with pytest.raises(RecordError, match=field):
        from_json(PassageReport, json.dumps(doc))


def test_a_not_read_wheel_has_no_peak_and_wheels_only_when_measured():
    rep = report()
    with pytest.raises(RecordError, match=r"not_read wheel has no peak"):
        dataclasses.replace(rep.wheels[2], peak_force_n=1e5)
    for status in ("no_impact_channels", "no_strain_data"):
        with pytest.raises(RecordError, match=rf"wheels: must be empty when impact_status is "
                                              rf"{status}"):
            dataclasses.replace(rep, impact_status=status)
        assert dataclasses.replace(rep, impact_status=status, wheels=()).wheels == ()
    with pytest.raises(RecordError, match=r"impact_status: cannot be not_weighed for a weighed"):
        dataclasses.replace(rep, impact_status="not_weighed", wheels=())
    with pytest.raises(RecordError, match=r"impact_status: must be one of"):
        dataclasses.replace(rep, impact_status="round", wheels=())


def test_a_version_2_report_reads_as_wheels_not_measured():
    rep = dataclasses.replace(report(), impact_status="no_impact_channels", wheels=())
    doc = json.loads(to_json(rep))
    del doc["impact_status"], doc["wheels"]
    old = from_json(PassageReport, json.dumps({**doc, "schema": "wim/passage_report/2"}))
    assert (old.impact_status, old.wheels) == ("no_impact_channels", ())
    assert to_json(old) == to_json(rep)
    with pytest.raises(RecordError, match=r"passage_report\.wheels: is not a key of "
                                          r"wim/passage_report/2"):
        from_json(PassageReport, json.dumps({**doc, "schema": "wim/passage_report/2",
                                             "wheels": []}))
