"""Whose impact is it: a wheel's own evidence, without the strikes of its neighbours.

Physics
    A flat strikes the rail once per revolution of ITS wheel: the strikes are 2 pi R
    apart in that wheel's rolling and sit where that wheel is. The blow does not stay
    under it. The rail carries it to the next wheels as a bending wave (a few hundred m/s
    at the impact's 0.2-1 kHz: the 1.8 m of a bogie in a few ms), the bogie frame carries
    it through the primary suspension, and the wheelset to the other rail (a rigid axle).
    The neighbours' contact forces rise in the same moment: simulated (model e, smooth
    rail, `wim-bench flats`), an 80 mm flat striking 8.7 Q on an empty Shimmns at 10 m/s
    lifts the other axle of its bogie by 0.24 Q within a millisecond, about 3 % of the
    strike, and the axles of the other bogie (7 m away) by 0.002 Q. A round wheel's own
    dynamic excess comes from the rail it rolls over and is in no such step with
    another wheel's blow.

The rule (`own_force`)
    A sample of wheel j is not j's evidence when another wheel k within ``reach_m``
    along the train (either rail: the same axle is 0 m away) has, within
    ``window_s + window_m / v`` of that instant, an excess over its own static load
    (P_k / Q_k - 1) at least ``strength`` times j's own (and at least ``strength`` x
    ``floor``). The window is the strike's duration (a flat of length L rolls over the
    rail in L / v; ``window_m`` covers half the longest flat that matters) and the rail's
    propagation (``window_s``). Such samples are NaN in j's own force: its peak, its
    strikes and its class come from the rest, while the bridges' reading of j (its peak
    force on the rail) is reported as measured.

    A flat wheel keeps its strikes: nothing near it is stronger in the same moment. Its
    neighbour loses the ~3 % echo and keeps what the rail does to it. Two flats in one
    bogie are both kept unless their strikes fall within the window of each other and
    one is more than ``strength`` times the other: the weaker one then goes unflagged
    behind the stronger one (whose alarm sends the wagon to the shop anyway). The rule
    only removes evidence, never adds any: no wheel is flagged because of it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter1d
from scipy.signal import find_peaks

from wim_estimator.errors import ConfigError

__all__ = ["ShakeRule", "WheelTrace", "own_force"]


@dataclass(frozen=True)
class ShakeRule:
    """When a wheel's force is another wheel's strike (module doc).

    Attributes
    ----------
    reach_m : wheels closer than this along the train (m) can shake each other: a bogie
        (1.8 m) and the next wagon's nearest axle (3.3 m on Shimmns), not the other bogie.
    window_s, window_m : the window is window_s + window_m / v (s) either side.
    strength : the other wheel's excess must be at least this times the wheel's own.
    floor : and at least ``strength`` x this excess (a fraction of its static load), so
        that noise on two round wheels takes nothing from either.
    """

    reach_m: float = 4.0
    window_s: float = 2e-3
    window_m: float = 0.05
    strength: float = 2.0
    floor: float = 0.1

    def __post_init__(self) -> None:
        for name in ("reach_m", "window_s", "window_m", "strength", "floor"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"shake_rule.{name}", f"must be finite and >= 0, got {v}")
        if self.strength < 1:
            raise ConfigError("shake_rule.strength", f"must be >= 1, got {self.strength}")


@dataclass(frozen=True, eq=False)
class WheelTrace:
    """One wheel's force where a bridge read it: samples ``k0`` .. ``k0 + n - 1`` of a
    grid common to every wheel of the passage (both rails).

    Attributes
    ----------
    k0 : first sample's index on the common grid. force_n : (n,) N, NaN where not read.
    static_load_n : Q (N). place_m : the axle's distance behind the train's front (m).
    speed_mps : speed over the zone (m/s). radius_m : the wheel's radius (m).
    """

    k0: int
    force_n: np.ndarray
    static_load_n: float
    place_m: float
    speed_mps: float
    radius_m: float


def own_force(traces: Sequence[WheelTrace], rate_hz: float,
              rule: ShakeRule = ShakeRule()) -> list[np.ndarray]:
    """Each wheel's own force (N, the shape of its ``force_n``): NaN where a stronger,
    simultaneous strike of a wheel within reach explains it (module doc).

    ``rate_hz`` is the common grid's sample rate (Hz).
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError("rate_hz", f"must be finite and > 0, got {rate_hz}")
    excess = [np.asarray(t.force_n, dtype=float) / t.static_load_n - 1.0 for t in traces]
    strikes = [_strikes(e, t, rate_hz, rule) for e, t in zip(excess, traces, strict=True)]
    places = np.array([t.place_m for t in traces])
    out = []
    for j, tj in enumerate(traces):
        ej = excess[j]
        half = max(0, round((rule.window_s + rule.window_m / tj.speed_mps) * rate_hz))
        need = rule.strength * np.maximum(np.where(np.isfinite(ej), ej, np.inf), rule.floor)
        shaken = np.zeros(ej.size, dtype=bool)
        a, b = tj.k0 - half, tj.k0 + ej.size + half  # k's excess over j's samples +- half
        for k in np.nonzero(np.abs(places - tj.place_m) <= rule.reach_m)[0]:
            if k == j:
                continue
            tk = traces[k]
            ek = _echo(strikes[k], a, b)
            lo, hi = max(a, tk.k0), min(b, tk.k0 + excess[k].size)
            if lo < hi:
                seg = excess[k][lo - tk.k0:hi - tk.k0]
                ek[lo - a:hi - a] = np.where(np.isfinite(seg), seg, ek[lo - a:hi - a])
            near = maximum_filter1d(ek, 2 * half + 1, mode="constant", cval=-np.inf)
            shaken |= near[half:half + ej.size] >= need
        out.append(np.where(shaken, np.nan, np.asarray(tj.force_n, dtype=float)))
    return out


@dataclass(frozen=True)
class _Strikes:
    """A wheel's read strikes and where its unread ones must be: sample indices on the
    common grid, their excess, the revolution period (samples) and its relative
    uncertainty."""

    at: np.ndarray
    excess: np.ndarray
    period: float
    period_tol: float


def _strikes(e: np.ndarray, trace: WheelTrace, rate_hz: float, rule: ShakeRule
             ) -> _Strikes:
    """The maxima of ``e`` above half its largest (and above strength x floor), at least a
    quarter revolution apart; the period from their spacing when there are two, else
    from 2 pi R (uncertain by the 5 % a worn wheel's radius can differ from its type's)."""
    period = 2.0 * math.pi * trace.radius_m / trace.speed_mps * rate_hz
    y = np.where(np.isfinite(e), e, -np.inf)
    top = float(y.max()) if y.size else -math.inf
    if top < rule.strength * rule.floor:
        return _Strikes(np.zeros(0, dtype=np.int64), np.zeros(0), period, 0.0)
    idx, _ = find_peaks(np.concatenate([[-np.inf], y, [-np.inf]]),
                        height=max(0.5 * top, rule.strength * rule.floor),
                        distance=max(1, int(0.25 * period)))
    idx = idx - 1
    tol = 0.05
    if idx.size >= 2:
        gaps = np.diff(idx)
        turns = np.maximum(np.round(gaps / period), 1.0)
        measured = float(np.median(gaps / turns))
        if abs(measured / period - 1.0) <= 0.1:
            period, tol = measured, 0.01
    return _Strikes(idx + trace.k0, y[idx], period, tol)


def _echo(s: _Strikes, a: int, b: int) -> np.ndarray:
    """(b - a,) over grid samples a .. b-1: the excess of the wheel's strikes where they
    fall one or more revolutions from a read one (within the period's uncertainty),
    -inf elsewhere. A flat strikes every revolution alike at one speed."""
    out = np.full(b - a, -np.inf)
    for at, ex in zip(s.at, s.excess, strict=True):
        n_lo = math.floor((a - at) / s.period) - 1
        n_hi = math.ceil((b - at) / s.period) + 1
        for n in range(n_lo, n_hi + 1):
            if n == 0:
                continue
            w = abs(n) * s.period_tol * s.period
            lo = max(a, math.floor(at + n * s.period - w))
            hi = min(b, math.ceil(at + n * s.period + w) + 1)
            if lo < hi:
                out[lo - a:hi - a] = np.maximum(out[lo - a:hi - a], ex)
    return out
