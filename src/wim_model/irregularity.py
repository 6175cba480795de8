"""Seeded random vertical rail profile from a published track-irregularity PSD.

Convention: r(x) in m, positive = DIP (rail surface lower than nominal), x in the site
frame (m). Spectra are ONE-SIDED in the spatial angular frequency Omega (rad/m):
S(Omega) in m^2/(rad/m), variance = integral of S over Omega > 0.

Spectra (`PSDS`):
``zhang2001`` (default; the form used by an open-source Python vehicle model citing
    Zhang et al. 2001): S = 2 pi A_v Omega_c^2 / ((Omega^2 + Omega_c^2) Omega^2),
    A_v = 2.095e-5 m^2 rad/m, Omega_c = 0.8242 rad/m. A_v and Omega_c are those of the
    FRA class-5 spectrum, whose standard form has the factor k = 0.25 instead of 2 pi,
    so this spectrum is 8 pi (25x) more severe than FRA class 5: read as one-sided over
    wavelengths 1-100 m it gives an RMS of about 43 mm (about 8 mm in 1-10 m); that
    open-source generator uses amplitudes sqrt(4 S dOmega), which doubles the variance.
``fra-class-5``, ``fra-class-6``: FRA vertical profile spectra,
    S = 0.25 A_v Omega_c^2 / ((Omega^2 + Omega_c^2) Omega^2), Omega_c = 0.8245 rad/m,
    A_v = 0.2095 and 0.0339 cm^2 rad/m (2.095e-5 and 3.39e-6 m^2 rad/m).

Generation (sum of cosines, evaluated by one inverse FFT): on a grid of spacing dx with
period P >= max(x1 - x0, 2 lambda_max), r(x_j) = sum_k sqrt(2 S(Omega_k) dOmega)
cos(Omega_k (x_j - x0) + phi_k) over the harmonics Omega_k = 2 pi k / P inside the
wavelength band [lambda_min, lambda_max] (default 1-100 m), deterministic amplitudes
and phases phi_k uniform in [0, 2 pi) from numpy ``default_rng(seed)``. Between grid
points a periodic cubic spline gives r and dr/dx, defined (periodically) for every x,
so wheels may read it before and after the modelled section without a jump.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline

from wim_msgs_py.errors import RecordError


def _psd_shape(scale_m2: float, omega_c: float) -> Callable[[np.ndarray], np.ndarray]:
    def psd(omega: np.ndarray) -> np.ndarray:
        o2 = np.asarray(omega, dtype=float) ** 2
        return scale_m2 * omega_c**2 / ((o2 + omega_c**2) * o2)

    return psd


# One-sided vertical-profile PSDs, S(Omega) in m^2/(rad/m), Omega in rad/m.
PSDS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "zhang2001": _psd_shape(2 * math.pi * 2.095e-5, 0.8242),
    "fra-class-5": _psd_shape(0.25 * 2.095e-5, 0.8245),
    "fra-class-6": _psd_shape(0.25 * 3.39e-6, 0.8245),
}


def psd_function(name: str) -> Callable[[np.ndarray], np.ndarray]:
    """The one-sided PSD S(Omega) (m^2/(rad/m)) of spectrum ``name`` (see `PSDS`)."""
    if name not in PSDS:
        raise RecordError("profile.psd", f"unknown spectrum {name!r}; known: {sorted(PSDS)}")
    return PSDS[name]


@dataclass(frozen=True)
class Profile:
    """A vertical rail profile r(x) (m, dip positive).

    Attributes
    ----------
    x0_m, x1_m : the generated stretch (m); outside it the profile repeats with period
        ``period_m`` (>= x1 - x0).
    spline : periodic cubic spline of r over one period from ``x0_m``; None = flat track.
    period_m : repetition length (m).
    """

    x0_m: float = 0.0
    x1_m: float = 0.0
    spline: CubicSpline | None = None
    period_m: float = math.inf

    @staticmethod
    def flat() -> Profile:
        """The perfectly smooth rail, r = 0."""
        return Profile()

    def _eval(self, x_m: np.ndarray, nu: int) -> np.ndarray:
        x = np.asarray(x_m, dtype=float)
        if self.spline is None:
            return np.zeros_like(x)
        return self.spline(np.mod(x - self.x0_m, self.period_m), nu)

    def r_m(self, x_m: np.ndarray) -> np.ndarray:
        """Profile dip r (m) at positions ``x_m`` (any shape, m)."""
        return self._eval(x_m, 0)

    def dr_dx(self, x_m: np.ndarray) -> np.ndarray:
        """Slope dr/dx (1) at positions ``x_m`` (any shape, m)."""
        return self._eval(x_m, 1)


def random_profile(x0_m: float, x1_m: float, *, seed: int | None, psd: str = "zhang2001",
                   dx_m: float = 0.05,
                   wavelength_band_m: tuple[float, float] = (1.0, 100.0)) -> Profile:
    """A seeded random profile over [x0_m, x1_m] from a one-sided PSD.

    Parameters
    ----------
    x0_m, x1_m : stretch to generate (m), x1 > x0.
    seed : seed of ``numpy.random.default_rng`` for the phases.
    psd : spectrum name (`PSDS`).
    dx_m : grid spacing (m); must resolve the shortest wavelength (<= lambda_min / 8).
    wavelength_band_m : (lambda_min, lambda_max) in m; harmonics outside are left out.
    """
    spectrum = psd_function(psd)
    lam_min, lam_max = wavelength_band_m
    if not (x1_m > x0_m and math.isfinite(x0_m) and math.isfinite(x1_m)):
        raise RecordError("profile.x1_m", f"must be finite and > x0_m, got [{x0_m}, {x1_m}]")
    if not (0 < lam_min < lam_max and math.isfinite(lam_max)):
        raise RecordError("profile.wavelength_band_m",
                          f"need 0 < min < max, got {(lam_min, lam_max)}")
    if not (0 < dx_m <= lam_min / 8):
        raise RecordError("profile.dx_m",
                          f"must be in (0, lambda_min / 8 = {lam_min / 8}], got {dx_m}")
    n = 2 * math.ceil(max(x1_m - x0_m, 2 * lam_max) / (2 * dx_m))
    period = n * dx_m
    d_omega = 2 * math.pi / period
    omega = d_omega * np.arange(n // 2 + 1)
    in_band = (omega >= 2 * math.pi / lam_max) & (omega <= 2 * math.pi / lam_min)
    amp = np.zeros(omega.size)
    amp[in_band] = np.sqrt(2.0 * spectrum(omega[in_band]) * d_omega)
    phase = np.random.default_rng(seed).uniform(0.0, 2 * math.pi, omega.size)
    # sum_k amp_k cos(Omega_k x + phi_k) = Re sum_k amp_k e^{i phi_k} e^{i Omega_k x} on the grid
    r = np.fft.irfft(amp * np.exp(1j * phase) * (n / 2.0), n)
    xs = dx_m * np.arange(n + 1)
    spline = CubicSpline(xs, np.append(r, r[0]), bc_type="periodic")
    return Profile(x0_m=float(x0_m), x1_m=float(x1_m), spline=spline, period_m=period)
