"""Hostile JSON documents: each is a RecordError naming the document or field, never a
crash, a hang or a site believed."""

from __future__ import annotations

import json
import time

import pytest

from wim_msgs_py.errors import RecordError
from wim_msgs_py.jsoncodec import MAX_DOCUMENT_CHARS, from_json, to_json
from wim_msgs_py.records import ChannelInfo, PassageReport, SiteInfo, TrackInfo, VehicleRead


def site(**kw) -> SiteInfo:
    chans = (ChannelInfo("lc_l_00", 0.0), ChannelInfo("lc_l_01", 0.6))
    return SiteInfo("km_1", chans, 1000.0, counter_heads_x_m={"entry": -10.0}, **kw)


def doc(**edits) -> str:
    d = json.loads(to_json(site()))
    d.update(edits)
    return json.dumps(d)


@pytest.mark.parametrize("cls", [SiteInfo, PassageReport, VehicleRead])
def test_a_document_100000_deep_is_refused_unparsed(cls):
    text = "[" * 100_000 + "]" * 100_000
    t0 = time.perf_counter()
    with pytest.raises(RecordError, match="nests 100000 levels"):
        from_json(cls, text)
    assert time.perf_counter() - t0 < 1.0
    with pytest.raises(RecordError, match="nests 17 levels"):
        from_json(SiteInfo, doc()[:-1] + ',"x":' + "[" * 16 + "]" * 16 + "}")


def test_brackets_inside_strings_do_not_count():
    name = "[" * 30 + '"' + "{" * 30  # json.dumps escapes the quote
    assert from_json(SiteInfo, doc(site_id=name)).site_id == name


def test_an_oversized_document_is_refused():
    with pytest.raises(RecordError, match="exceeds the limit"):
        from_json(SiteInfo, doc(site_id="x" * MAX_DOCUMENT_CHARS))


def test_an_integer_beyond_64_bits_is_refused():
    read = VehicleRead(1, "v", "t", 0, 10.0, (1.0, 9.0), 20.0)
    d = json.loads(to_json(read))
    d["stamp_ns"] = 2**64
    with pytest.raises(RecordError, match=r"vehicle_read\.stamp_ns: must fit in 64 bits"):
        from_json(VehicleRead, json.dumps(d))


def test_an_integer_beyond_a_double_is_refused_naming_the_field():
    d = json.loads(to_json(VehicleRead(1, "v", "t", 0, 10.0, (1.0, 9.0), 20.0)))
    d["length_m"] = 10**400  # an integer literal of 401 digits: no double holds it
    with pytest.raises(RecordError, match=r"length_m: an integer beyond the range of a double"):
        from_json(VehicleRead, json.dumps(d))


@pytest.mark.parametrize(("edit", "field"), [
    (lambda d: d.update(sample_rate_hz="Infinity"), "site.sample_rate_hz"),
    (lambda d: d.update(sample_rate_hz=1e9), "site.sample_rate_hz"),
    (lambda d: d.update(rfid_x_m="NaN"), "site.rfid_x_m"),
    (lambda d: d["counter_heads_x_m"].update(exit=1e12), "site.counter_heads_x_m.exit"),
    (lambda d: d["channels"][1].update(x_m=1e300), "channel lc_l_01.x_m"),
    (lambda d: d["channels"][1].update(range="Infinity"), "channel lc_l_01.range"),
    (lambda d: d["channels"][1].update(unit="kN"), "channel lc_l_01.unit"),
    (lambda d: d["sensor"].update(bandwidth_hz="Infinity"), "sensor.bandwidth_hz"),
    (lambda d: d["sensor"].update(zeta="NaN"), "sensor.zeta"),
    (lambda d: d.update(site_id="a/b"), "site.site_id"),
    (lambda d: d.update(channels=[]), "site.channels"),
    (lambda d: d.update(track_preset=None), "site.track"),
    (lambda d: d.update(track=json.loads(to_json(site(track_preset=None,
                                                      track=TrackInfo())))["track"]),
     "site.track"),
])
def test_an_insane_site_is_not_believed(edit, field):
    d = json.loads(to_json(site()))
    edit(d)
    with pytest.raises(RecordError, match=field.replace(".", r"\.")):
        from_json(SiteInfo, json.dumps(d))


def test_a_load_cell_off_the_declared_sleepers_is_named():
    d = json.loads(to_json(site(track_preset=None, track=TrackInfo())))
    d["track"]["sleeper_spacing_m"] = 0.65
    with pytest.raises(RecordError, match=r"site\.channels\[1\]\.x_m.*sleeper_spacing_m"):
        from_json(SiteInfo, json.dumps(d))
    d["track"]["rail"]["I_m4"] = "NaN"
    d["channels"][1]["x_m"] = 0.65
    with pytest.raises(RecordError, match=r"track\.rail\.I_m4: must be a finite number"):
        from_json(SiteInfo, json.dumps(d))


def test_every_documented_version_reads_and_others_do_not():
    d = json.loads(to_json(site()))
    assert d["schema"] == "wim/site_info/3" and d["track"] is None
    v2 = {k: v for k, v in d.items() if k != "impacts"} | {"schema": "wim/site_info/2"}
    assert from_json(SiteInfo, json.dumps(v2)) == site()
    with pytest.raises(RecordError, match=r"site_info\.impacts: is not a key of "
                                          r"wim/site_info/2"):
        from_json(SiteInfo, json.dumps({**v2, "impacts": None}))
    v1 = {k: v for k, v in v2.items() if k != "track"} | {"schema": "wim/site_info/1"}
    assert from_json(SiteInfo, json.dumps(v1)) == site()
    with pytest.raises(RecordError, match=r"site_info\.track: is not a key of wim/site_info/1"):
        from_json(SiteInfo, json.dumps({**v1, "track": None}))
    with pytest.raises(RecordError, match=r"site_info\.schema: expected one of"):
        from_json(SiteInfo, json.dumps({**d, "schema": "wim/site_info/4"}))


def test_impact_channels_are_checked_and_must_share_a_crib():
    from wim_msgs_py.records import ImpactChannels, ShearBridge

    bridges = (ShearBridge("sb_l_00", "left", 0.05, 0.55), ShearBridge("sb_r_00", "right",
                                                                        0.05, 0.55))
    imp = ImpactChannels(bridges, 10_000.0, 2_000.0)
    with_impacts = site(track_preset=None, track=TrackInfo(), impacts=imp)
    assert from_json(SiteInfo, to_json(with_impacts)) == with_impacts
    assert imp.on_rail("right") == bridges[1:] and imp.channel_names == ("sb_l_00", "sb_r_00")
    d = json.loads(to_json(with_impacts))
    d["impacts"]["bridges"][0]["x_b_m"] = 0.65  # past the sleeper at 0.6 m
    with pytest.raises(RecordError, match=r"impacts\.bridges\[0\]\.x_b_m.*share a crib"):
        from_json(SiteInfo, json.dumps(d))
    for bad, field in (({"bandwidth_hz": 6000.0}, "impacts.bandwidth_hz"),
                       ({"sample_rate_hz": "NaN"}, "impacts.sample_rate_hz"),
                       ({"bridges": []}, "impacts.bridges")):
        d = json.loads(to_json(with_impacts))
        d["impacts"].update(bad)
        with pytest.raises(RecordError, match=field.replace(".", r"\.")):
            from_json(SiteInfo, json.dumps(d))
    d = json.loads(to_json(with_impacts))
    d["impacts"]["bridges"][1]["name"] = d["channels"][0]["name"]
    with pytest.raises(RecordError, match=r"also load-cell stream channels"):
        from_json(SiteInfo, json.dumps(d))


@pytest.mark.parametrize(("key", "value"), [
    ("axle_offsets_m", ["NaN"]), ("axle_offsets_m", [1.0, "Infinity"]),
    ("length_m", "Infinity"), ("speed_mps", "NaN"),
])
def test_a_vehicle_read_with_a_number_that_is_not_finite_is_refused(key, value):
    d = json.loads(to_json(VehicleRead(1, "v", "t", 0, 10.0, (1.0, 9.0), 20.0)))
    d[key] = value
    with pytest.raises(RecordError, match=rf"vehicle v\.{key}"):
        from_json(VehicleRead, json.dumps(d))
