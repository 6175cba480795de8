"""Measuring chain of one channel: true quantity -> recorded samples (seed 4.1).

The chain, in this order, is: second-order dynamics G(s) of the seed's eq. 11
at the simulation step; sampling at the sensor's rate; a constant bias; white
noise; quantisation; saturation at the range. G(s) is the forward model's
(`wim_model.sensor.apply_bandwidth`), the same function the estimator's basis uses.

Noise distributions (``noise``):

- ``uniform``: independent samples uniform in [-A, +A] with
  A = noise_pct / 100 * range (the benchmark: 5 % of 100 kN = +-5 kN; its
  standard deviation is A / sqrt(3));
- ``gaussian``: independent normal samples with standard deviation
  sigma = noise_pct / 100 * range.

Bias: B = bias_pct / 100 * range with a random sign per channel (+-1 with equal
probability), constant over the run. Quantisation: rounding to the nearest
multiple of a step, given either as ``step`` (channel unit) or as ``bits``
over the span [-range, +range] (step = 2 range / 2**bits). Saturation: the
recorded value is clipped to that span [-range, +range].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from wim_model.sensor import apply_bandwidth
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import SensorDynamics

NOISE_KINDS = ("uniform", "gaussian")


@dataclass(frozen=True, kw_only=True)
class SensorSpec:
    """What lies between a true quantity and its recorded samples (all channels alike).

    Attributes
    ----------
    dynamics : second-order G(s) (``bandwidth_hz`` None = infinite bandwidth).
    noise_pct : white-noise amplitude as % of the range (see module doc for ``noise``).
    noise : ``uniform`` or ``gaussian``.
    bias_pct : constant bias as % of the range, random sign per channel.
    bits : quantisation over [-range, +range] with 2**bits levels (None = none).
    step : quantisation step in the channel unit (None = none); exclusive with ``bits``.
    sample_rate_hz : output sample rate (Hz).
    """

    dynamics: SensorDynamics = field(default_factory=SensorDynamics)
    noise_pct: float = 0.0
    noise: str = "uniform"
    bias_pct: float = 0.0
    bits: int | None = None
    step: float | None = None
    sample_rate_hz: float = 1000.0

    def __post_init__(self) -> None:
        _check(self.full_scale > 0, "range", f"must be > 0, got {self.full_scale}")
        _check(self.noise_pct >= 0, "noise_pct", f"must be >= 0, got {self.noise_pct}")
        _check(self.noise in NOISE_KINDS, "noise", f"must be one of {NOISE_KINDS}")
        _check(self.bias_pct >= 0, "bias_pct", f"must be >= 0, got {self.bias_pct}")
        _check(self.bits is None or self.bits >= 1, "bits", f"must be >= 1, got {self.bits}")
        _check(self.step is None or self.step > 0, "step", f"must be > 0, got {self.step}")
        _check(self.bits is None or self.step is None, "bits", "give bits or step, not both")
        _check(
            math.isfinite(self.sample_rate_hz) and self.sample_rate_hz > 0,
            "sample_rate_hz",
            f"must be finite and > 0, got {self.sample_rate_hz}",
        )

    @property
    def full_scale(self) -> float:
        """The range in the channel unit; the recorded span is [-range, +range]."""
        raise NotImplementedError

    @property
    def quantum(self) -> float | None:
        """Quantisation step in the channel unit, or None."""
        if self.bits is not None:
            return 2.0 * self.full_scale / 2.0**self.bits
        return self.step


@dataclass(frozen=True, kw_only=True)
class LoadCellSpec(SensorSpec):
    """Load cell under a rail seat; ``range_n`` full scale (N), span [-range_n, +range_n]."""

    range_n: float = 100e3

    @property
    def full_scale(self) -> float:
        return self.range_n


@dataclass(frozen=True, kw_only=True)
class StrainGaugeSpec(SensorSpec):
    """Rail strain gauge; ``range_strain`` full scale (1, i.e. m/m), infinite bandwidth default."""

    range_strain: float = 1e-3
    dynamics: SensorDynamics = field(default_factory=lambda: SensorDynamics(bandwidth_hz=None))

    @property
    def full_scale(self) -> float:
        return self.range_strain


def _check(ok: bool, field_name: str, reason: str) -> None:
    if not ok:
        raise RecordError(field_name, reason)


def resample(t_s: np.ndarray, x: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample signals at ``rate_hz`` from t_s[0] on, up to t_s[-1].

    When the simulation step divides the sample period (to 1e-9 relative) the
    samples are the simulated values themselves (every k-th; then ``samples`` is a
    read-only strided VIEW of ``x``, so long per-axle histories are not copied);
    otherwise they are linearly interpolated between simulation steps.

    Parameters
    ----------
    t_s : array, shape (n_t,), increasing simulation times (s).
    x : array, shape (n_ch, n_t).
    rate_hz : output sample rate (Hz).

    Returns
    -------
    sample_t_s : array, shape (n_s,); samples : array, shape (n_ch, n_s).
    """
    t_s = np.asarray(t_s, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    period = 1.0 / rate_hz
    n_s = math.floor(float(t_s[-1] - t_s[0]) / period * (1 + 1e-12)) + 1
    sample_t = t_s[0] + np.arange(n_s) / rate_hz
    if len(t_s) > 1:
        dt = (t_s[-1] - t_s[0]) / (len(t_s) - 1)
        ratio = period / dt
        k = round(ratio)
        if k >= 1 and abs(ratio - k) < 1e-9 * ratio:
            return sample_t, x[:, ::k][:, :n_s]
    pos = np.interp(sample_t, t_s, np.arange(len(t_s), dtype=np.float64))
    i0 = np.minimum(np.floor(pos).astype(np.intp), len(t_s) - 1)
    i1 = np.minimum(i0 + 1, len(t_s) - 1)
    w = pos - i0
    return sample_t, x[:, i0] * (1.0 - w) + x[:, i1] * w


def disturb(samples: np.ndarray, spec: SensorSpec, rng: np.random.Generator) -> np.ndarray:
    """Add bias and noise, then quantise and saturate (see module doc).

    Random draws, in this order: bias signs, shape (n_ch,); noise, shape (n_ch, n_s).

    Parameters
    ----------
    samples : array, shape (n_ch, n_s), sampled output of G(s).
    spec : sensor specification.
    rng : numpy Generator; the only source of randomness.
    """
    y = np.array(samples, dtype=np.float64)
    fs = spec.full_scale
    signs = rng.choice(np.array([-1.0, 1.0]), size=y.shape[0])
    y += (spec.bias_pct / 100.0 * fs * signs)[:, None]
    amp = spec.noise_pct / 100.0 * fs
    if spec.noise == "uniform":
        y += rng.uniform(-amp, amp, size=y.shape)
    else:
        y += rng.normal(0.0, amp, size=y.shape)
    q = spec.quantum
    if q is not None:
        y = np.round(y / q) * q
    return np.clip(y, -fs, fs)


def measure(
    t_s: np.ndarray, true: np.ndarray, spec: SensorSpec, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Record true signals as the sensor would.

    Parameters
    ----------
    t_s : array, shape (n_t,), uniform simulation times (s).
    true : array, shape (n_ch, n_t), the true quantity (N for load cells, strain for gauges).
    spec : sensor specification.
    rng : numpy Generator (bias signs and noise).

    Returns
    -------
    sample_t_s : array, shape (n_s,), sample times (s), first at t_s[0].
    samples : array, shape (n_ch, n_s), recorded values.
    """
    t_s = np.asarray(t_s, dtype=np.float64)
    true = np.atleast_2d(np.asarray(true, dtype=np.float64))
    if true.shape[-1] != t_s.shape[0]:
        raise RecordError("true", f"has {true.shape[-1]} columns for {t_s.shape[0]} times")
    if t_s.shape[0] < 2:
        raise RecordError("t_s", "needs at least two simulation steps")
    steps = np.diff(t_s)
    dt = float(steps.mean())
    if not (dt > 0) or np.max(np.abs(steps - dt)) > 1e-6 * dt:
        raise RecordError("t_s", "must be uniformly spaced and increasing")
    filtered = apply_bandwidth(true, dt, spec.dynamics)
    sample_t, sampled = resample(t_s, filtered, spec.sample_rate_hz)
    return sample_t, disturb(sampled, spec, rng)
