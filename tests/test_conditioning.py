import numpy as np
import pytest
from scipy import signal

from wim_estimator.conditioning import (
    ChannelCalibration,
    Conditioner,
    ConditioningConfig,
    SectionOccupancy,
    StreamFilter,
    apply_filter_spec,
    calibration_from_mapping,
    design_sos,
)
from wim_estimator.errors import ConfigError
from wim_estimator.health import HealthLimits
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import AxleDetection, ChannelInfo, FilterSpec, SampleBlock, SiteInfo

RATE = 1000.0
SITE = SiteInfo(site_id="s", channels=tuple(ChannelInfo(name=f"lc_l_{i:02d}", x_m=0.6 * i)
                                            for i in range(10)),
                sample_rate_hz=RATE, counter_heads_x_m={"entry": -10.0, "exit": 15.4})
NAMES = SITE.channel_names


def blocks_of(data, sizes, t0_ns=0):
    out, k = [], 0
    for n in sizes:
        out.append(SampleBlock(stamp_ns=t0_ns + round(k * 1e9 / RATE), rate_hz=RATE,
                               channels=NAMES, data=data[:, k:k + n]))
        k += n
    assert k == data.shape[1]
    return out


def run(cond, data, sizes, **kw):
    return np.concatenate([cond.process(b, **kw).data for b in blocks_of(data, sizes)], axis=1)


def gain_db(sos, f_hz):
    _, h = signal.sosfreqz(sos, worN=[f_hz], fs=RATE)
    return 20 * np.log10(np.abs(h[0]))


@pytest.mark.parametrize(("order", "fc"), [(2, 20.0), (4, 50.0), (8, 120.0)])
def test_lowpass_is_minus_3_db_at_the_cutoff(order, fc):
    sos = design_sos(FilterSpec(lowpass_hz=fc, lowpass_order=order), RATE)
    assert gain_db(sos, fc) == pytest.approx(-3.0103, abs=0.01)
    assert gain_db(sos, 1e-3) == pytest.approx(0.0, abs=1e-6)
    # Butterworth roll-off: at 2 fc about -6 n dB (bilinear warping makes it steeper)
    assert gain_db(sos, 2 * fc) < -6.0 * order + 0.5


def test_the_stream_filter_has_the_designed_response():
    """A sine at f_c comes out at 1/sqrt(2) of its amplitude (independent of sosfreqz)."""
    spec = FilterSpec(lowpass_hz=50.0, lowpass_order=4)
    t = np.arange(4000) / RATE
    x = np.sin(2 * np.pi * 50.0 * t)[None, :].repeat(10, axis=0)
    f = StreamFilter(spec, RATE, 10, steady=False)
    y = np.concatenate([f.process(x[:, k:k + 250]) for k in range(0, 4000, 250)], axis=1)
    amp = np.sqrt(2 * np.mean(y[0, 2000:] ** 2))
    assert amp == pytest.approx(1 / np.sqrt(2), rel=2e-3)


def test_notch_removes_its_frequency_and_keeps_dc():
    spec = FilterSpec(notch_hz=(50.0,), notch_q=10.0)
    sos = design_sos(spec, RATE)
    assert gain_db(sos, 50.0) < -100.0
    assert gain_db(sos, 0.01) == pytest.approx(0.0, abs=1e-6)
    # the -3 dB edges are f0 +- f0 / (2 Q), up to the bilinear transform's warping
    assert gain_db(sos, 50.0 + 2.5) == pytest.approx(-3.01, abs=0.15)
    assert gain_db(sos, 50.0 - 2.5) == pytest.approx(-3.01, abs=0.15)


@pytest.mark.parametrize("with_nan", [False, True])
def test_block_size_does_not_change_the_output(with_nan):
    rng = np.random.default_rng(3)
    data = 200.0 + rng.normal(0, 50.0, (10, 3000))
    data[:, 1200:1500] += 4e4  # an axle
    if with_nan:
        data[4, 700:705] = np.nan
    # the caller's word on the section (constant here); the level veto, which decides
    # per block, out of the way (occupied_fraction 1: never)
    cfg = ConditioningConfig(filter=FilterSpec(lowpass_hz=40.0, lowpass_order=4,
                                               notch_hz=(50.0, 150.0)), tare_tau_s=0.5,
                             occupied_fraction=1.0)
    whole = run(Conditioner(SITE, cfg), data, [3000], section_clear=True)
    sizes = list(rng.integers(1, 97, size=50))
    sizes.append(3000 - sum(sizes))
    assert sizes[-1] > 0
    pieces = run(Conditioner(SITE, cfg), data, sizes, section_clear=True)
    assert np.array_equal(np.isnan(whole), np.isnan(pieces))
    np.testing.assert_allclose(pieces, whole, rtol=0, atol=1e-12 * np.nanmax(np.abs(whole)))
    if with_nan:
        assert np.isnan(whole[4, 700:705]).all() and np.isfinite(whole[4, 705:]).all()


def test_apply_filter_spec_is_the_stream_filter_from_rest():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(3, 500))
    spec = FilterSpec(lowpass_hz=30.0, lowpass_order=3, notch_hz=(50.0,))
    f = StreamFilter(spec, RATE, 3, steady=False)
    y = np.concatenate([f.process(x[:, :123]), f.process(x[:, 123:])], axis=1)
    np.testing.assert_allclose(apply_filter_spec(x, spec, RATE), y, rtol=0, atol=1e-13)
    np.testing.assert_array_equal(apply_filter_spec(x, FilterSpec(), RATE), x)
    np.testing.assert_array_equal(apply_filter_spec(x, None, RATE), x)


def test_steady_start_does_not_ring_on_an_offset():
    cfg = ConditioningConfig(filter=FilterSpec(lowpass_hz=20.0, lowpass_order=4), tare=False)
    out = run(Conditioner(SITE, cfg), np.full((10, 500), 1234.5), [100] * 5)
    np.testing.assert_allclose(out, 1234.5, rtol=1e-12)


def test_tare_converges_while_clear_and_holds_while_occupied():
    rng = np.random.default_rng(7)
    bias = rng.uniform(-300, 300, 10)
    clear = bias[:, None] + rng.uniform(-5000, 5000, (10, 10_000))  # 10 s, 5% noise
    cond = Conditioner(SITE, ConditioningConfig(tare_tau_s=2.0))
    run(cond, clear, [100] * 100, section_clear=True)
    # EMA of uniform noise: std of the mean ~ sigma * sqrt(alpha / 2), sigma = 5000/sqrt(3)
    alpha = 1 / (RATE * 2.0)
    tol = 5 * 5000 / np.sqrt(3) * np.sqrt(alpha / 2)
    np.testing.assert_allclose(cond.tare, bias, atol=tol)
    before = cond.tare
    load = bias[:, None] + 4e4 + np.zeros((10, 1000))
    out = run(cond, load, [100] * 10, section_clear=False)
    np.testing.assert_array_equal(cond.tare, before)
    expect = np.broadcast_to(4e4 + bias[:, None] - before[:, None], out.shape)
    np.testing.assert_allclose(out, expect, rtol=1e-12)


def test_tare_time_constant():
    cond = Conditioner(SITE, ConditioningConfig(tare_tau_s=1.0))
    run(cond, np.zeros((10, 2000)), [500] * 4, section_clear=True)
    run(cond, np.full((10, 1000), 100.0), [250] * 4, section_clear=True)  # one tau of a step
    np.testing.assert_allclose(cond.tare, 100.0 * (1 - np.exp(-1.0)), rtol=1e-3)


def test_tare_without_the_callers_word_freezes_under_load():
    cond = Conditioner(SITE, ConditioningConfig(tare_tau_s=0.5, occupied_fraction=0.05))
    run(cond, np.full((10, 2000), 50.0), [100] * 20)
    np.testing.assert_allclose(cond.tare, 50.0)
    run(cond, np.full((10, 500), 50.0 + 3e4), [100] * 5)  # 30% of range: occupied
    np.testing.assert_allclose(cond.tare, 50.0)


def test_calibration_gains_and_offsets():
    cal = calibration_from_mapping({"lc_l_01": 2.0, "lc_l_02": {"gain": 0.5, "offset": 10.0}},
                                   NAMES)
    assert cal["lc_l_01"] == ChannelCalibration(2.0, 0.0)
    cond = Conditioner(SITE, ConditioningConfig(tare=False, calibration=cal))
    out = run(cond, np.full((10, 100), 30.0), [100])
    assert out[1, 0] == 60.0 and out[2, 0] == 10.0 and out[0, 0] == 30.0
    with pytest.raises(ConfigError, match=r"calibration\.lc_x"):
        calibration_from_mapping({"lc_x": 1.0}, NAMES)
    with pytest.raises(ConfigError, match=r"calibration\.lc_l_01"):
        calibration_from_mapping({"lc_l_01": {"gain": 0.0}}, NAMES)
    with pytest.raises(ConfigError, match=r"calibration\.lc_l_01"):
        calibration_from_mapping({"lc_l_01": "big"}, NAMES)


def test_bad_filter_and_bad_blocks():
    with pytest.raises(ConfigError, match=r"filter\.lowpass_hz"):
        design_sos(FilterSpec(lowpass_hz=600.0), RATE)
    with pytest.raises(RecordError, match=r"filter\.notch_q"):
        FilterSpec(notch_hz=(50.0,), notch_q=0.0)
    cond = Conditioner(SITE)
    with pytest.raises(RecordError) as err:
        cond.process(SampleBlock(stamp_ns=0, rate_hz=500.0, channels=NAMES,
                                 data=np.zeros((10, 5))))
    assert err.value.field == "block.rate_hz"
    with pytest.raises(RecordError) as err:
        cond.process(SampleBlock(stamp_ns=0, rate_hz=RATE, channels=("a",), data=np.zeros((1, 5))))
    assert err.value.field == "block.channels"
    stream = dict(cond.health()[-1].values)
    assert stream["rejected_blocks"] == "2"


# --- channel health -------------------------------------------------------------------


def healthy(n, rng, load=False):
    x = rng.normal(0.0, 500.0, (10, n))
    if load:
        x[:, n // 3: 2 * n // 3] += 4e4
    return x


def statuses(cond):
    return {s.hardware_id or "stream": s for s in cond.health()}


def levels(cond):
    return {k: (s.level, s.message) for k, s in statuses(cond).items() if s.level != "ok"}


def feed(cond, data, t0_s, size=100):
    for b in blocks_of(data, [size] * (data.shape[1] // size), t0_ns=round(t0_s * 1e9)):
        cond.process(b)
    return t0_s + data.shape[1] / RATE


def test_health_is_stale_then_ok():
    cond = Conditioner(SITE)
    assert {s.level for s in cond.health()} == {"stale"}
    feed(cond, healthy(1000, np.random.default_rng(0)), 0.0)
    assert levels(cond) == {}


@pytest.mark.parametrize("kind", ["nonfinite", "all_nonfinite", "saturated", "stuck", "dead"])
def test_each_channel_condition_is_detected_and_cleared(kind):
    rng = np.random.default_rng(5)
    cond = Conditioner(SITE, ConditioningConfig(health=HealthLimits(stuck_samples=300,
                                                                    hold_s=0.5)))
    t = feed(cond, healthy(1000, rng), 0.0)
    bad = healthy(1000, rng, load=True)
    if kind == "nonfinite":
        bad[3, 500:510] = np.nan
        bad[3, 600] = np.inf
        expect = ("warn", "nonfinite")
    elif kind == "all_nonfinite":
        bad[3, 900:] = np.nan  # the whole last block
        expect = ("error", "nonfinite")
    elif kind == "saturated":
        bad[3, 800:820] = 1e5  # the range
        expect = ("warn", "saturated")
    elif kind == "stuck":
        bad = healthy(1000, rng)  # neighbours vary (noise) but carry no load
        bad[3, 200:] = 1234.0
        expect = ("error", "stuck")
    else:
        bad[3, :] = 0.0  # a cut cable: no response while neighbours see an axle
        expect = ("error", "stuck, dead")
    t = feed(cond, bad, t)
    got = levels(cond)
    assert got.pop("lc_l_03") == expect
    assert got == {}
    status = statuses(cond)["lc_l_03"]
    assert status.name == "wim/s/conditioning/lc_l_03"
    t = feed(cond, healthy(1000, rng, load=True), t)
    assert levels(cond) == {}


def test_stuck_and_dead_are_not_raised_on_an_idle_noise_free_section():
    cond = Conditioner(SITE, ConditioningConfig(health=HealthLimits(stuck_samples=50)))
    feed(cond, np.zeros((10, 2000)), 0.0)
    assert levels(cond) == {}


def test_missing_blocks_warn_on_the_stream_then_clear():
    rng = np.random.default_rng(2)
    cond = Conditioner(SITE, ConditioningConfig(health=HealthLimits(hold_s=0.5)))
    blocks = blocks_of(healthy(2000, rng), [100] * 20)
    for i, b in enumerate(blocks[:10]):
        if i != 4:
            cond.process(b)
    stream = statuses(cond)["stream"]
    assert stream.level == "warn"
    assert dict(stream.values)["missing_samples"] == "100"
    for b in blocks[10:]:
        cond.process(b)
    assert statuses(cond)["stream"].level == "ok"


def test_mask_bad_channels_blanks_a_stuck_one():
    rng = np.random.default_rng(4)
    cond = Conditioner(SITE, ConditioningConfig(mask_bad_channels=True,
                                                health=HealthLimits(stuck_samples=100)))
    x = healthy(600, rng)
    x[6] = 777.0
    out = run(cond, x, [100] * 6)
    assert np.isnan(out[6, 100:]).all()
    assert np.isfinite(np.delete(out, 6, axis=0)).all()


def test_section_occupancy_from_the_axle_counter():
    occ = SectionOccupancy(SITE, margin_s=0.5, timeout_s=5.0)
    s = 1_000_000_000
    assert occ.clear(0, s)
    for i, t in enumerate((1.0, 1.1)):
        occ.add(AxleDetection(stamp_ns=round(t * s), head="entry", axle_index=i))
    assert occ.clear(0, round(0.4 * s))  # before the first axle
    assert occ.clear(round(0.4 * s), round(0.6 * s))  # causal: no margin before it
    assert not occ.clear(round(0.9 * s), round(1.05 * s))  # the block of the first axle
    assert not occ.clear(round(1.2 * s), round(1.3 * s))
    occ.add(AxleDetection(stamp_ns=round(2.0 * s), head="exit", axle_index=0))
    assert not occ.clear(round(2.1 * s), round(2.2 * s))  # one axle still inside
    occ.add(AxleDetection(stamp_ns=round(2.1 * s), head="exit", axle_index=1))
    assert not occ.clear(round(2.2 * s), round(2.3 * s))  # within the margin after it left
    assert occ.clear(round(2.7 * s), round(2.8 * s))
    # an exit detection that never comes: clear again after the timeout
    occ.add(AxleDetection(stamp_ns=round(10.0 * s), head="entry", axle_index=0))
    assert not occ.clear(round(12.0 * s), round(12.1 * s))
    assert occ.clear(round(16.0 * s), round(16.1 * s))


def test_section_occupancy_with_one_head():
    site = SiteInfo(site_id="s", channels=SITE.channels, sample_rate_hz=RATE,
                    counter_heads_x_m={"only": 0.0})
    occ = SectionOccupancy(site, margin_s=0.5)
    occ.add(AxleDetection(stamp_ns=10**9, head="only", axle_index=0))
    assert not occ.clear(round(0.6e9), round(0.7e9))
    assert occ.clear(round(1.6e9), round(1.7e9))


def test_samples_far_beyond_the_declared_range_are_masked_not_weighed():
    rng = np.random.default_rng(3)
    clean = 50.0 + rng.normal(0, 1.0, (10, 2000))
    wild = clean.copy()
    wild[4, 1000:1005] = 1e12  # five samples far over the 100 kN range
    spec = ConditioningConfig(filter=FilterSpec(lowpass_hz=100.0))
    a = run(Conditioner(SITE, spec), clean, [100] * 20)
    b = run(Conditioner(SITE, spec), wild, [100] * 20)
    assert np.isnan(b[4, 1000:1005]).all()
    keep = ~np.isnan(b)
    assert keep.sum() == b.size - 5
    # held at the last good value through the filter: the rest barely moves (a 5-sample
    # hold of noise, not a 1e12 step ringing through the filter and the tare)
    assert np.nanmax(np.abs(b - a)) < 5.0
    assert np.array_equal(a[:4], b[:4])


def test_a_train_the_counter_missed_is_not_tared_away():
    rng = np.random.default_rng(5)
    data = 200.0 + rng.normal(0, 50.0, (10, 6000))
    data[3:6, 3000:3400] += 4e4  # wheels on three neighbouring rail seats
    data[8, 4500:] += 2e4  # one channel's zero jumps: it alone must not freeze the tare
    cfg = ConditioningConfig(tare_tau_s=0.5)
    out = run(Conditioner(SITE, cfg), data, [100] * 60, section_clear=True)  # "clear"
    # the axle comes through whole (the tare froze at the noise level, not at the load)
    assert np.mean(out[3:6, 3000:3400]) == pytest.approx(4e4, rel=0.01)
    # the jumped channel is tracked as a clear section's tare: what is left of the jump
    # decays as exp(-t / tau) (the exponential average, t from the jump)
    t_s = (np.arange(5800, 6000) - 4500) / RATE
    assert np.mean(out[8, 5800:]) == pytest.approx(np.mean(2e4 * np.exp(-t_s / 0.5)), rel=0.1)
