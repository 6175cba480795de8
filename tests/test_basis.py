"""The influence basis: physics (static limit, G(s) lag), interpolation, disk cache and key."""

import dataclasses
import math

import numpy as np
import pytest

from wim_estimator import basis as basis_mod
from wim_estimator.basis import BasisConfig, compute_basis, get_basis
from wim_model.track import build_track, track_preset
from wim_msgs_py.records import FilterSpec, SensorDynamics

SMALL = BasisConfig(track_preset("paper"), (0.0, 0.6), 1000.0, SensorDynamics(20.0, 0.7),
                    speeds_mps=(15.0, 25.0), dx_m=0.02)


@pytest.fixture(autouse=True)
def _no_memo(monkeypatch):
    monkeypatch.setattr(basis_mod, "_MEMO", {})


def test_slow_basis_equals_static_influence_lines():
    """At 1 m/s with infinite bandwidth the basis is the static rail-seat influence line
    (the Ct damping lean is ~Ct v beta / Kt ~ 0.7 % of the slope, ~0.1 % of the peak)."""
    chx = (0.0, 2.4, 5.4)
    cfg = BasisConfig(track_preset("paper"), chx, 1000.0, SensorDynamics(None), speeds_mps=(1.0,),
                      dx_m=0.01)
    b = compute_basis(cfg)
    track = build_track(track_preset("paper"))
    idx = track.sleeper_index(chx)
    x = b.x_rel_m[::25]
    for j, xj in enumerate(chx):
        inside = (x + xj > track.x_start_m + 0.1) & (x + xj < track.x_end_m - 0.1)
        static = np.array([track.static_solve([(xx + xj, 1.0)]).support_force_n[idx[j]]
                           for xx in x[inside]])
        dyn = b.values[0, j, ::25][inside]
        assert np.abs(dyn - static).max() < 3e-3 * static.max()


def test_sensor_lag_moves_the_peak_by_v_tau():
    """G(s) delays a slow signal by its group delay tau = 2 zeta / omega_n: the influence
    line's peak moves v tau past the channel."""
    b = compute_basis(SMALL)
    wn = 2 * math.pi * 20.0
    tau = 2 * 0.7 / wn
    for iv, v in enumerate(SMALL.speeds_mps):
        peak_x = b.x_rel_m[np.argmax(b.values[iv, 0])]
        assert peak_x == pytest.approx(v * tau, rel=0.35)


def test_speed_interpolation_close_to_exact(tmp_path):
    grid = get_basis(SMALL, cache=tmp_path)
    exact = compute_basis(dataclasses.replace(SMALL, speeds_mps=(20.0,)))
    diff = np.abs(grid.at_speed(20.0) - exact.values[0]).max() / exact.values.max()
    assert diff < 0.01, diff  # 10 m/s grid step; the default grid is 2.5 m/s


def test_cache_hit_returns_identical_arrays(tmp_path, monkeypatch):
    first = get_basis(SMALL, cache=tmp_path)
    files = list(tmp_path.glob("basis-*.npz"))
    assert len(files) == 1 and SMALL.key() in files[0].name
    monkeypatch.setattr(basis_mod, "_MEMO", {})
    monkeypatch.setattr(basis_mod, "compute_basis", lambda c: pytest.fail("recomputed"))
    second = get_basis(SMALL, cache=tmp_path)
    assert second.key == first.key
    np.testing.assert_array_equal(second.values, first.values)
    np.testing.assert_array_equal(second.speed_mps, first.speed_mps)


def test_damaged_cache_file_is_recomputed(tmp_path):
    (tmp_path / f"basis-{SMALL.key()}.npz").write_bytes(b"not an npz")
    assert get_basis(SMALL, cache=tmp_path).values.shape == (2, 2, 801)


def test_key_changes_with_every_input():
    variants = [
        dataclasses.replace(SMALL, track=track_preset("two-layer")),
        dataclasses.replace(SMALL, channel_x_m=(0.0, 1.2)),
        dataclasses.replace(SMALL, sample_rate_hz=2000.0),
        dataclasses.replace(SMALL, sensor=SensorDynamics(20.0, 0.6)),
        dataclasses.replace(SMALL, sensor=SensorDynamics(None)),
        dataclasses.replace(SMALL, filter_spec=FilterSpec(lowpass_hz=100.0)),
        dataclasses.replace(SMALL, speeds_mps=(15.0, 30.0)),
        dataclasses.replace(SMALL, dx_m=0.01),
        dataclasses.replace(SMALL, x_range_m=(-6.0, 9.0)),
        dataclasses.replace(SMALL, rail="right"),
    ]
    keys = {v.key() for v in variants}
    assert len(keys) == len(variants) and SMALL.key() not in keys
    # an identity filter is "no filter": the same key
    assert dataclasses.replace(SMALL, filter_spec=FilterSpec()).key() == SMALL.key()


def test_filter_is_in_the_basis():
    """A low-pass in the conditioning lowers and delays the basis as it does the data."""
    plain = compute_basis(dataclasses.replace(SMALL, speeds_mps=(25.0,)))
    filt = compute_basis(dataclasses.replace(SMALL, speeds_mps=(25.0,),
                                             filter_spec=FilterSpec(lowpass_hz=15.0)))
    assert filt.values.max() < plain.values.max()
    assert np.argmax(filt.values[0, 0]) > np.argmax(plain.values[0, 0])
    # the static content (area under the line) is kept: both filters have unit DC gain
    assert filt.values[0, 0].sum() == pytest.approx(plain.values[0, 0].sum(), rel=2e-3)
