"""The sensor's own dynamics, G(s) of the seed's eq. 11, shared by the simulator and the basis.

A load cell (or strain bridge and its amplifier) is a second-order low-pass
G(s) = wn^2 / (s^2 + 2 zeta wn s + wn^2), wn = 2 pi ``bandwidth_hz``, DC gain 1
(`wim_msgs_py.records.SensorDynamics`). ``apply_bandwidth`` is its one
implementation: the simulator records through it and the estimator filters its
influence basis with it, so simulated and modelled dynamics are the same function.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal

from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import SensorDynamics

__all__ = ["apply_bandwidth", "discrete_bandwidth"]


def discrete_bandwidth(dt_s: float, dynamics: SensorDynamics) -> tuple[np.ndarray, np.ndarray]:
    """The digital filter (b, a) that applies G(s) exactly to a piecewise-linear input.

    G(s) = wn^2 / (s^2 + 2 zeta wn s + wn^2), wn = 2 pi bandwidth_hz, discretised
    with a first-order hold (``scipy.signal.cont2discrete``, method ``foh``): for
    an input that is linear between samples the output samples are exact.

    Parameters
    ----------
    dt_s : sample step of the input (s), > 0.
    dynamics : the G(s); ``bandwidth_hz`` must not be None.

    Returns
    -------
    b, a : numerator and denominator, shape (3,) each, for ``scipy.signal.lfilter``.
    """
    if dynamics.bandwidth_hz is None:
        raise RecordError("bandwidth_hz", "is None (infinite): there is no filter to build")
    if not (dt_s > 0):
        raise RecordError("dt_s", f"must be > 0, got {dt_s}")
    wn = 2.0 * math.pi * dynamics.bandwidth_hz
    num, den, _ = signal.cont2discrete(
        ([wn * wn], [1.0, 2.0 * dynamics.zeta * wn, wn * wn]), dt_s, method="foh"
    )
    b = np.asarray(num, dtype=np.float64).ravel()
    a = np.asarray(den, dtype=np.float64).ravel()
    return b / a[0], a / a[0]


def apply_bandwidth(x: np.ndarray, dt_s: float, dynamics: SensorDynamics) -> np.ndarray:
    """Pass signals through the sensor's G(s) (seed eq. 11), started at rest.

    The filter starts in the steady state of a constant input equal to the
    first sample (G has DC gain 1), so a signal that starts flat has no start
    transient. Pure: same inputs, same output.

    Parameters
    ----------
    x : array, shape (n_ch, n_t) or (n_t,), uniformly sampled every ``dt_s``.
    dt_s : sample step (s).
    dynamics : the G(s); ``bandwidth_hz`` None returns a copy of ``x``.

    Returns
    -------
    y : array of the shape of ``x``, float64.
    """
    x = np.asarray(x, dtype=np.float64)
    if dynamics.bandwidth_hz is None or x.shape[-1] == 0:
        return x.copy()
    b, a = discrete_bandwidth(dt_s, dynamics)
    zi = signal.lfilter_zi(b, a) * x[..., :1]
    y, _ = signal.lfilter(b, a, x, axis=-1, zi=zi)
    return y
