import math

import numpy as np
import pytest
from scipy import integrate

from wim_model.sensor import apply_bandwidth
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import SensorDynamics
from wim_sim.sensors import LoadCellSpec, StrainGaugeSpec, measure

DYN = SensorDynamics(bandwidth_hz=20.0, zeta=0.7)


def step_response(t, fn_hz, zeta):
    """Closed-form unit-step response of wn^2 / (s^2 + 2 zeta wn s + wn^2), zeta < 1."""
    wn = 2 * math.pi * fn_hz
    sigma, wd = zeta * wn, wn * math.sqrt(1 - zeta**2)
    return 1 - np.exp(-sigma * t) * (np.cos(wd * t) + sigma / wd * np.sin(wd * t))


def test_step_response_matches_closed_form():
    # Input 0 at t=0, 1 from t=dt on, linear in between: the exact output is
    # (R(t) - R(t - dt)) / dt with R the ramp response = integral of the step response.
    dt = 1e-3
    n = 200
    x = np.ones(n)
    x[0] = 0.0
    y = apply_bandwidth(x[None, :], dt, DYN)[0]

    def ramp(t):
        if t <= 0:
            return 0.0
        return integrate.quad(lambda tau: step_response(tau, 20.0, 0.7), 0, t)[0]

    expected = np.array([(ramp(k * dt) - ramp((k - 1) * dt)) / dt for k in range(n)])
    np.testing.assert_allclose(y, expected, atol=1e-9)
    # and the peak overshoot of a zeta = 0.7 system, exp(-pi zeta / sqrt(1 - zeta^2))
    assert y.max() - 1 == pytest.approx(math.exp(-math.pi * 0.7 / math.sqrt(1 - 0.49)), rel=1e-2)


def test_dc_gain_one_and_no_start_transient():
    x = np.full((3, 500), 42.0)
    x[1] *= -2
    np.testing.assert_allclose(apply_bandwidth(x, 1e-3, DYN), x, rtol=1e-12)


def test_gain_and_phase_at_natural_frequency():
    dt, fn = 1e-4, 20.0
    t = np.arange(0, 2.0, dt)
    y = apply_bandwidth(np.sin(2 * math.pi * fn * t)[None, :], dt, DYN)[0]
    tail = t > 1.0  # transient gone
    # |G(j wn)| = 1 / (2 zeta), phase -90 deg: y = -cos(wn t) / (2 zeta)
    np.testing.assert_allclose(y[tail], -np.cos(2 * math.pi * fn * t[tail]) / 1.4, atol=2e-4)


def test_infinite_bandwidth_is_identity():
    x = np.random.default_rng(0).normal(size=(2, 50))
    np.testing.assert_array_equal(apply_bandwidth(x, 1e-3, SensorDynamics(None)), x)


def test_filter_works_per_channel():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(3, 300))
    both = apply_bandwidth(x, 1e-3, DYN)
    for i in range(3):
        np.testing.assert_allclose(both[i], apply_bandwidth(x[i : i + 1], 1e-3, DYN)[0])


def ideal(**kw):
    return LoadCellSpec(dynamics=SensorDynamics(None), **kw)


def test_uniform_noise_statistics():
    t = np.arange(0, 20.0, 1e-3)
    spec = ideal(noise_pct=5.0)
    _, s = measure(t, np.zeros((4, t.size)), spec, np.random.default_rng(3))
    amp = 5e3
    assert np.all(np.abs(s) <= amp)
    assert s.max() > 0.999 * amp and s.min() < -0.999 * amp
    assert abs(s.mean()) < 4 * amp / math.sqrt(3) / math.sqrt(s.size)
    assert s.std() == pytest.approx(amp / math.sqrt(3), rel=0.01)


def test_gaussian_noise_statistics():
    t = np.arange(0, 20.0, 1e-3)
    _, s = measure(
        t, np.zeros((2, t.size)), ideal(noise_pct=1.0, noise="gaussian"), np.random.default_rng(4)
    )
    assert s.std() == pytest.approx(1e3, rel=0.01)
    assert abs(s.mean()) < 4 * 1e3 / math.sqrt(s.size)


def test_bias_sign_and_amplitude():
    t = np.arange(0, 0.1, 1e-3)
    _, s = measure(t, np.full((200, t.size), 1e4), ideal(bias_pct=0.2), np.random.default_rng(5))
    offsets = s - 1e4
    assert np.allclose(offsets, offsets[:, :1])  # constant over time
    np.testing.assert_allclose(np.abs(offsets), 200.0)
    n_pos = int(np.sum(offsets[:, 0] > 0))
    assert 60 < n_pos < 140  # random sign, both present (binomial 200, 1/2)


def test_quantisation_step_from_bits_and_from_step():
    t = np.arange(0, 1.0, 1e-3)
    x = np.linspace(-5e4, 5e4, t.size)[None, :]
    _, s = measure(t, x, ideal(bits=12), np.random.default_rng(0))
    q = 2e5 / 4096
    np.testing.assert_allclose(s / q, np.round(s / q), atol=1e-9)
    assert np.max(np.abs(s - x)) <= q / 2 + 1e-9
    _, s2 = measure(t, x, ideal(step=250.0), np.random.default_rng(0))
    assert set(np.unique(np.round(s2 / 250.0, 9) % 1)) == {0.0}


def test_saturation_at_range():
    t = np.arange(0, 1.0, 1e-3)
    x = np.linspace(-3e5, 3e5, t.size)[None, :]
    _, s = measure(t, x, ideal(), np.random.default_rng(0))
    np.testing.assert_array_equal(s, np.clip(x, -1e5, 1e5))


def test_sampling_picks_simulation_steps_or_interpolates():
    t = np.arange(0, 1.0 + 1e-9, 2.5e-4)
    x = (3 * t + 1)[None, :]
    st, s = measure(t, x, ideal(sample_rate_hz=1000.0), np.random.default_rng(0))
    np.testing.assert_allclose(st, np.arange(1001) * 1e-3, atol=1e-12)
    np.testing.assert_allclose(s[0], 3 * st + 1, rtol=1e-12)
    st, s = measure(t, x, ideal(sample_rate_hz=700.0), np.random.default_rng(0))
    np.testing.assert_allclose(s[0], 3 * st + 1, rtol=1e-12)  # linear input: interpolation exact


def test_same_seed_same_output_other_seed_differs():
    t = np.arange(0, 1.0, 1e-3)
    spec = LoadCellSpec(noise_pct=5, bias_pct=0.2)
    x = np.zeros((10, t.size))
    a = measure(t, x, spec, np.random.default_rng(7))[1]
    b = measure(t, x, spec, np.random.default_rng(7))[1]
    c = measure(t, x, spec, np.random.default_rng(8))[1]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_strain_gauge_spec_scales_with_its_range():
    t = np.arange(0, 1.0, 1e-3)
    _, s = measure(
        t, np.zeros((1, t.size)), StrainGaugeSpec(noise_pct=10.0), np.random.default_rng(0)
    )
    assert np.max(np.abs(s)) <= 1e-4


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"noise_pct": -1}, "noise_pct"),
        ({"noise": "pink"}, "noise"),
        ({"range_n": 0}, "range"),
        ({"bits": 8, "step": 1.0}, "bits"),
        ({"sample_rate_hz": 0}, "sample_rate_hz"),
    ],
)
def test_bad_spec_names_field(kwargs, field):
    with pytest.raises(RecordError) as e:
        LoadCellSpec(**kwargs)
    assert e.value.field == field
