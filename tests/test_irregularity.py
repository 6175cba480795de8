"""Random rail profile: spectrum, variance, seeding, derivative."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.signal import welch

from wim_model.irregularity import PSDS, Profile, psd_function, random_profile
from wim_msgs_py.errors import RecordError

BAND_M = (1.0, 100.0)


@pytest.mark.parametrize("name", sorted(PSDS))
def test_welch_psd_matches_target_over_the_band(name):
    dx = 0.05
    prof = random_profile(0.0, 8000.0, seed=5, psd=name, dx_m=dx, wavelength_band_m=BAND_M)
    r = prof.r_m(np.arange(0.0, 8000.0, dx))
    f, s_f = welch(r, fs=1 / dx, nperseg=2**13)  # one-sided, m^2 per (cycle/m)
    omega, s_omega = 2 * math.pi * f, s_f / (2 * math.pi)
    target = psd_function(name)
    # Octave bands well inside the wavelength band (its sharp edges leak in Welch).
    edges = 2 * math.pi / np.array([50.0, 25.0, 12.5, 6.25, 3.125, 1.5625])
    for lo, hi in itertools.pairwise(edges):
        sel = (omega >= lo) & (omega < hi)
        ratio = s_omega[sel].mean() / target(omega[sel]).mean()
        assert ratio == pytest.approx(1.0, abs=0.10), (lo, hi)


def test_variance_is_the_integral_of_the_one_sided_psd():
    prof = random_profile(0.0, 2000.0, seed=2, wavelength_band_m=BAND_M)
    x = np.arange(0.0, prof.period_m, 0.05)
    om = np.linspace(2 * math.pi / BAND_M[1], 2 * math.pi / BAND_M[0], 400001)
    var = np.trapezoid(psd_function("zhang2001")(om), om)
    # One period holds every harmonic exactly; the discrete sum vs the integral differs
    # only by the quadrature of the steep low-frequency end.
    assert np.mean(prof.r_m(x) ** 2) == pytest.approx(var, rel=0.03)


def test_seeding_and_flat():
    a = random_profile(-50.0, 50.0, seed=1)
    b = random_profile(-50.0, 50.0, seed=1)
    c = random_profile(-50.0, 50.0, seed=2)
    x = np.linspace(-60.0, 60.0, 1001)
    np.testing.assert_array_equal(a.r_m(x), b.r_m(x))
    assert np.abs(a.r_m(x) - c.r_m(x)).max() > 1e-4
    flat = Profile.flat()
    assert np.all(flat.r_m(x) == 0) and np.all(flat.dr_dx(x) == 0)
    assert flat.r_m(x).shape == x.shape


def test_slope_is_the_derivative_and_the_profile_is_smooth_past_its_ends():
    prof = random_profile(0.0, 40.0, seed=3, psd="fra-class-6")
    x = np.linspace(-20.0, 60.0, 4001)
    h = 1e-4
    fd = (prof.r_m(x + h) - prof.r_m(x - h)) / (2 * h)
    assert np.abs(prof.dr_dx(x) - fd).max() < 1e-6 * max(1.0, np.abs(fd).max())
    # Periodic continuation: no jump where the generated stretch ends.
    assert prof.period_m >= 40.0
    x0 = np.array([prof.x0_m - 1e-9, prof.x0_m + 1e-9])
    assert abs(np.diff(prof.r_m(x0))[0]) < 1e-9


def test_bad_input_names_the_field():
    with pytest.raises(RecordError, match=r"profile\.psd"):
        random_profile(0.0, 10.0, seed=1, psd="nope")
    with pytest.raises(RecordError, match=r"profile\.x1_m"):
        random_profile(10.0, 0.0, seed=1)
    with pytest.raises(RecordError, match=r"profile\.dx_m"):
        random_profile(0.0, 10.0, seed=1, dx_m=0.5)
