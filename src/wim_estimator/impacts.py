"""Wheel impacts from rail shear bridges: per wheel the peak force, the dynamic ratio, the
strikes and their spacing, a class and the flat's length.

Sensing
    Each rail carries a shear bridge in each of n consecutive cribs (between sleepers)
    over a zone several wheel circumferences long (2 pi R = 2.89 m for R = 0.46 m; the
    default 20 cribs of 0.6 m, 12 m, are 4.1 of them), so every wheel's flat strikes
    inside it four times; a bridge reads a wheel alone over 2/3 of its crib, so about
    2.8 of the four strikes are read and two or more in about 9 of 10 wheels (a
    strike in the sleeper's third is not read). A bridge's two web gauges sit
    at x_a < x_b in ONE crib; no support lies between them, so the statics of that piece
    of rail give V(x_a) - V(x_b) = the force of the wheel between them, whatever the
    track does (the classic shear-bridge load zone). The rail's material damping is
    viscous (Rayleigh [C] = alpha [M] + beta [K]: the section force is
    k (eps + beta d eps/dt)), so the force is read from the strain with that law:
    F = (I t G / Q) (dgamma + beta d(dgamma)/dt), after a low-pass at ``bandwidth_hz``
    (for the seed's beta = 3 ms the strain alone is a 53 Hz low-pass of the force and
    smears a 2-5 ms impact away).

Per wheel (one rail, wheel positions from the weighing's kinematics)
    P_j(t) = F_b(t) while wheel j is between the gauges of bridge b (``margin_m`` from
    both), NaN elsewhere. The detection statistic is the dynamic ratio R = max P_j / Q_j
    (Q_j the static wheel load from the weighing), against a limit that grows with speed
    (`DetectionLimits`), and the repeat (`repeat_ratio`): 1 + the weaker excess of the
    two strongest maxima a whole number of revolutions apart. A flat strikes once per
    revolution, as hard each time (the blow depends on the flat, the speed and the
    load, not on the rail), so its second strike read is about as strong as its first;
    a round wheel's peaks come from the rail (its profile's short waves), where the
    rail is, and two large ones fall a whole number of wheel circumferences apart only
    by chance. Where the round wheels' largest peaks reach the weakest flats' (40 m/s),
    the repeat separates them: it uses every strike the bridges read, not the best
    read one alone. It needs two strikes read, hence a zone of several circumferences.
    Strikes are the maxima of P_j well above Q_j; their spacings should be multiples
    of 2 pi R (the flat comes round once per revolution). Class:
    ``round`` (both below their limits), ``flat`` (one strike, or strikes 2 pi R apart),
    ``out_of_round`` (strikes without that spacing, e.g. a polygonised wheel's several
    bumps per revolution).

Flat length
    The peak of a flat's impact grows with its length at a given speed and static load;
    `ImpactTable` holds that relation as computed on the nominal site (`calibrate` in
    ``wim_estimator.bench.flats``) and `flat_length` inverts it, with the 1-sigma spread
    over where the flat strikes in the bridges and the measurement noise.

Other statistics (compared in ``wim-bench flats``): `cepstrum_statistic` (the power
cepstrum of P_j - Q_j at the quefrency of one revolution) and `wavelet_statistic`
(the largest Mexican-hat wavelet coefficient of P_j / Q_j at impact scales).
"""

from __future__ import annotations

import functools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.signal import butter, find_peaks, sosfiltfilt

from wim_estimator.errors import ConfigError
from wim_msgs_py.records import WheelResult
from wim_msgs_py.vocabulary import WheelClass

__all__ = [
    "CribBridge", "DetectionLimits", "ImpactSite", "ImpactTable", "WheelClass", "WheelId",
    "WheelResult", "bridge_forces", "bridge_forces_of", "cepstrum_statistic", "default_table",
    "detect_wheel", "flat_length", "not_read", "repeat_ratio", "table_path",
    "wavelet_statistic",
    "wheel_force",
]


@dataclass(frozen=True)
class CribBridge:
    """Two web shear gauges at ``x_a_m`` < ``x_b_m`` (m, site frame) in one crib."""

    x_a_m: float
    x_b_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.x_a_m) and math.isfinite(self.x_b_m)
                and self.x_a_m < self.x_b_m):
            raise ConfigError("bridge.x_m", f"needs finite x_a < x_b, got {self.x_a_m}, "
                              f"{self.x_b_m}")


@dataclass(frozen=True)
class ImpactSite:
    """The impact channels of one rail and how to read them.

    Attributes
    ----------
    bridges : the crib bridges, in order of x.
    shear_n_per_strain : I t G / Q of the rail (N per unit web shear strain).
    rail_damping_s : the rail's Rayleigh beta (s); 0 for an elastic rail.
    sample_rate_hz : the bridges' sample rate (Hz).
    bandwidth_hz : low-pass of the processing (Hz), below the Nyquist frequency; at
        speed v it is min(bandwidth_hz, bandwidth_hz_per_mps v): a strike lasts about
        L / v, so a slow wheel's impact needs less bandwidth, and the rail-damping term
        beta dF/dt amplifies the gauge noise in proportion to the bandwidth.
    margin_m : a wheel is read by a bridge only this far inside its gauges (m): the
        finite-element rail's shear is exact only outside the gauge's element.
    """

    bridges: tuple[CribBridge, ...]
    shear_n_per_strain: float
    rail_damping_s: float
    sample_rate_hz: float
    bandwidth_hz: float = 1500.0
    bandwidth_hz_per_mps: float = 50.0
    margin_m: float = 0.05

    def __post_init__(self) -> None:
        if not self.bridges:
            raise ConfigError("impact_site.bridges", "needs at least one bridge")
        for name in ("shear_n_per_strain", "sample_rate_hz", "bandwidth_hz",
                     "bandwidth_hz_per_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"impact_site.{name}", f"must be finite and > 0, got {v}")
        if not (math.isfinite(self.rail_damping_s) and self.rail_damping_s >= 0):
            raise ConfigError("impact_site.rail_damping_s", "must be finite and >= 0")
        if self.bandwidth_hz >= 0.5 * self.sample_rate_hz:
            raise ConfigError("impact_site.bandwidth_hz", "must be below half the sample rate")

    @staticmethod
    def cribs(first_sleeper_x_m: float, n_cribs: int, sleeper_spacing_m: float,
              inset_m: float, **kw: float) -> ImpactSite:
        """Bridges in ``n_cribs`` consecutive cribs from the sleeper at
        ``first_sleeper_x_m``, gauges ``inset_m`` from each sleeper (m)."""
        x0 = first_sleeper_x_m + sleeper_spacing_m * np.arange(n_cribs)
        return ImpactSite(bridges=tuple(CribBridge(float(x + inset_m),
                                                   float(x + sleeper_spacing_m - inset_m))
                                        for x in x0), **kw)

    @property
    def gauge_x_m(self) -> tuple[float, ...]:
        """Gauge positions in channel order: a0, b0, a1, b1, ... (m)."""
        return tuple(x for b in self.bridges for x in (b.x_a_m, b.x_b_m))

    @property
    def zone_m(self) -> tuple[float, float]:
        """Start and end of the measuring zone (m)."""
        return self.bridges[0].x_a_m, self.bridges[-1].x_b_m


def bridge_forces(site: ImpactSite, shear_strain: np.ndarray, speed_mps: float) -> np.ndarray:
    """(n_bridges, n_t) force between each bridge's gauges (N, downward positive).

    Parameters
    ----------
    shear_strain : (2 n_bridges, n_t) web shear strains in `ImpactSite.gauge_x_m` order,
        sampled at ``site.sample_rate_hz``.
    speed_mps : the train's speed over the zone (m/s), sets the bandwidth.
    """
    g = np.asarray(shear_strain, dtype=float)
    if g.ndim != 2 or g.shape[0] != 2 * len(site.bridges):
        raise ConfigError("shear_strain", f"must have shape ({2 * len(site.bridges)}, n_t), "
                          f"got {g.shape}")
    return bridge_forces_of(site, g[0::2] - g[1::2], speed_mps)


def bridge_forces_of(site: ImpactSite, strain_difference: np.ndarray, speed_mps: float
                     ) -> np.ndarray:
    """(n_bridges, n_t) the bridges' forces (N) from what a full bridge reads: the
    difference gamma(x_a) - gamma(x_b) of its web shear strains, (n_bridges, n_t) at
    ``site.sample_rate_hz`` (`bridge_forces` from the gauges themselves)."""
    if not (math.isfinite(speed_mps) and speed_mps > 0):
        raise ConfigError("speed_mps", f"must be finite and > 0, got {speed_mps}")
    d = np.asarray(strain_difference, dtype=float)
    if d.ndim != 2 or d.shape[0] != len(site.bridges):
        raise ConfigError("strain_difference", f"must have shape ({len(site.bridges)}, n_t), "
                          f"got {d.shape}")
    if not np.all(np.isfinite(d)):
        raise ConfigError("shear_strain", "must be finite")
    d = d * site.shear_n_per_strain
    if d.shape[1] > 15:
        f_c = min(site.bandwidth_hz, site.bandwidth_hz_per_mps * speed_mps)
        sos = butter(4, f_c, fs=site.sample_rate_hz, output="sos")
        d = sosfiltfilt(sos, d, axis=1)
    if site.rail_damping_s > 0 and d.shape[1] > 1:
        d = d + site.rail_damping_s * np.gradient(d, 1.0 / site.sample_rate_hz, axis=1)
    return d


def wheel_force(site: ImpactSite, forces_n: np.ndarray, wheel_x_m: np.ndarray) -> np.ndarray:
    """(n_wheels, n_t) each wheel's force where a bridge reads it alone, NaN elsewhere.

    Parameters
    ----------
    forces_n : (n_bridges, n_t) `bridge_forces`. wheel_x_m : (n_wheels, n_t) positions (m).
    """
    x = np.asarray(wheel_x_m, dtype=float)
    out = np.full(x.shape, np.nan)
    for b, br in enumerate(site.bridges):
        inside = (x > br.x_a_m + site.margin_m) & (x < br.x_b_m - site.margin_m)
        alone = inside & (inside.sum(axis=0) == 1)[None, :]
        rows, cols = np.nonzero(alone)
        out[rows, cols] = forces_n[b, cols]
    return out


@dataclass(frozen=True)
class ImpactTable:
    """Peak dynamic ratio of a flat's strike as a function of length, speed and load.

    Attributes
    ----------
    lengths_m : (n_l,) flat lengths (m), increasing. speeds_mps : (n_v,) increasing.
    loads_n : (n_q,) static wheel loads (N), increasing.
    ratio : (n_q, n_v, n_l) median peak ratio P_max / Q read by the bridges.
    spread : (n_q, n_v, n_l) its standard deviation over where the flat strikes.
    """

    lengths_m: np.ndarray
    speeds_mps: np.ndarray
    loads_n: np.ndarray
    ratio: np.ndarray
    spread: np.ndarray

    def at(self, speed_mps: float, load_n: float) -> tuple[np.ndarray, np.ndarray]:
        """(ratio, spread) over the lengths at one speed and load (linear in both,
        clamped to the table)."""
        def weights(grid: np.ndarray, v: float) -> tuple[int, int, float]:
            if grid.size == 1:
                return 0, 0, 0.0
            i = int(np.clip(np.searchsorted(grid, v) - 1, 0, grid.size - 2))
            w = float(np.clip((v - grid[i]) / (grid[i + 1] - grid[i]), 0.0, 1.0))
            return i, i + 1, w

        qa, qb, wq = weights(self.loads_n, load_n)
        va, vb, wv = weights(self.speeds_mps, speed_mps)

        def mix(a: np.ndarray) -> np.ndarray:
            lo = (1 - wv) * a[qa, va] + wv * a[qa, vb]
            hi = (1 - wv) * a[qb, va] + wv * a[qb, vb]
            return (1 - wq) * lo + wq * hi

        return mix(self.ratio), mix(self.spread)

    def to_json(self, path: Path) -> None:
        path.write_text(json.dumps({k: np.asarray(getattr(self, k)).tolist() for k in
                                    ("lengths_m", "speeds_mps", "loads_n", "ratio", "spread")},
                                   indent=1) + "\n")

    @staticmethod
    def from_json(path: Path) -> ImpactTable:
        d = json.loads(Path(path).read_text())
        t = ImpactTable(*(np.asarray(d[k], dtype=float) for k in
                          ("lengths_m", "speeds_mps", "loads_n", "ratio", "spread")))
        shape = (t.loads_n.size, t.speeds_mps.size, t.lengths_m.size)
        if t.ratio.shape != shape or t.spread.shape != shape:
            raise ConfigError("impact_table.ratio", f"must have shape {shape}")
        return t


def table_path() -> Path:
    """The shipped `ImpactTable` (JSON; ``wim-bench flats --calibrate`` computes it on the
    ``paper`` track, Shimmns wagons empty and loaded, 5-40 m/s)."""
    return Path(str(resources.files("wim_estimator") / "data" / "impact_table.json"))


@functools.cache
def default_table() -> ImpactTable:
    """The shipped `ImpactTable`, read once."""
    return ImpactTable.from_json(table_path())


# Relative 1-sigma of a length read from the nominal site's table on a real one (track
# 5-10 % off nominal, FRA class 5/6 rail profile, 3 % weighing error): 1.4826 x the
# median absolute length error of `wim-bench flats` (5.3 %).
SITE_LENGTH_SIGMA_REL = 0.08


def flat_length(table: ImpactTable, ratio: float, speed_mps: float, load_n: float,
                ratio_sigma: float = 0.0, site_sigma_rel: float = SITE_LENGTH_SIGMA_REL
                ) -> tuple[float, float]:
    """Flat length (m) and its 1-sigma (m) from a measured peak dynamic ratio.

    The table's ratio is made increasing in length (a running maximum) and inverted by
    linear interpolation; sigma combines the table's spread and ``ratio_sigma`` through
    the slope, sqrt(spread^2 + ratio_sigma^2) / (d ratio / d length), with
    ``site_sigma_rel`` x length for the site's departure from the table's nominal one.
    Ratios beyond the table are clamped to its longest flat.
    """
    r, s = table.at(speed_mps, load_n)
    r = np.maximum.accumulate(r)
    lengths = table.lengths_m
    length = float(np.interp(ratio, r, lengths))
    i = int(np.clip(np.searchsorted(lengths, length) - 1, 0, lengths.size - 2))
    slope = max((r[i + 1] - r[i]) / (lengths[i + 1] - lengths[i]), 1e-6)
    spread = float(np.interp(length, lengths, s))
    return length, math.hypot(math.hypot(spread, ratio_sigma) / slope, site_sigma_rel * length)


@dataclass(frozen=True)
class DetectionLimits:
    """When a wheel is not round, and what counts as a strike.

    A wheel is not round when its own peak ratio R (`wim_estimator.attribution`) exceeds
    ``detect_ratio(v, Q)`` = 1 + excess(v) (load_ref_n / Q)^load_exponent: a round wheel's
    dynamic excess over the rail's irregularities grows with speed, and relative to its
    static load it is larger on a light wheel (the unsprung mass is the same). excess(v)
    is the table ``excess`` at ``speeds_mps``, linear between them, the first value below
    them and the last segment's slope above them. The defaults are set on a training
    campaign of their own seeds (``wim-bench flats --train``,
    `wim_estimator.bench.flat_limits`: the level a round wheel exceeds with probability
    1e-4 at 5-30 m/s and more at 40 m/s, 0.05 % over the five speeds, shared with
    the repeat). A wheel is also not round when its repeat (`repeat_ratio`) exceeds
    ``repeat_limit(v, Q)``, the same law with the table ``repeat_excess`` (None: not
    used). A maximum of the own P / Q above 1 + strike_fraction (R - 1) counts as a
    strike; ``spacing_tol`` is the relative tolerance of the 2 pi R spacing.
    """

    speeds_mps: tuple[float, ...] = (5.0, 10.0, 20.0, 30.0, 40.0)
    # wim-bench flats --train --reps 16 --round-wagons 100 --lengths-mm 30 40 50 60 80
    # (20 cribs): 500 wagons, 3600 round wheels, 0 of them above these; 400 of 400 flats
    # >= 30 mm
    excess: tuple[float, ...] = (0.1559, 0.252, 0.3803, 0.4458, 0.5474)
    repeat_excess: tuple[float, ...] | None = (0.1405, 0.2209, 0.2255, 0.3591, 0.4239)
    load_ref_n: float = 110e3
    load_exponent: float = 0.48
    strike_fraction: float = 0.5
    spacing_tol: float = 0.05

    def __post_init__(self) -> None:
        v, e = np.asarray(self.speeds_mps, float), np.asarray(self.excess, float)
        if v.ndim != 1 or v.size < 1 or v.shape != e.shape:
            raise ConfigError("limits.excess", f"needs one value per speed of speeds_mps "
                              f"({v.size}), got {e.size}")
        if not (np.all(np.isfinite(v)) and np.all(np.diff(v) > 0) and v[0] > 0):
            raise ConfigError("limits.speeds_mps", f"must be positive and increasing, got "
                              f"{self.speeds_mps}")
        if not (np.all(np.isfinite(e)) and np.all(e > 0)):
            raise ConfigError("limits.excess", f"must be finite and > 0, got {self.excess}")
        if self.repeat_excess is not None:
            r = np.asarray(self.repeat_excess, float)
            if r.shape != v.shape or not (np.all(np.isfinite(r)) and np.all(r > 0)):
                raise ConfigError("limits.repeat_excess", f"needs one finite value > 0 per "
                                  f"speed of speeds_mps ({v.size}), got {self.repeat_excess}")
        for name in ("load_ref_n", "load_exponent", "strike_fraction", "spacing_tol"):
            x = getattr(self, name)
            if not (math.isfinite(x) and x >= 0):
                raise ConfigError(f"limits.{name}", f"must be finite and >= 0, got {x}")

    def excess_at(self, speed_mps: float, table: Sequence[float] | None = None) -> float:
        """excess(v) at ``load_ref_n`` (the table ``excess``, or ``table``; see the class
        doc)."""
        v, e = self.speeds_mps, self.excess if table is None else table
        if len(v) >= 2 and speed_mps > v[-1]:
            return e[-1] + (e[-1] - e[-2]) / (v[-1] - v[-2]) * (speed_mps - v[-1])
        return float(np.interp(speed_mps, v, e))

    def detect_ratio(self, speed_mps: float, static_load_n: float) -> float:
        """The own peak ratio above which a wheel at ``speed_mps`` with load Q is not
        round."""
        return self._limit(speed_mps, static_load_n, self.excess)

    def repeat_limit(self, speed_mps: float, static_load_n: float) -> float:
        """The repeat (`repeat_ratio`) above which the wheel is not round (inf: not used)."""
        if self.repeat_excess is None:
            return math.inf
        return self._limit(speed_mps, static_load_n, self.repeat_excess)

    def _limit(self, speed_mps: float, static_load_n: float, table: Sequence[float]) -> float:
        """1 + the excess of ``table`` at v, scaled to the load Q (the class doc's law)."""
        scale = (self.load_ref_n / static_load_n) ** self.load_exponent
        return 1.0 + self.excess_at(speed_mps, table) * scale


def _strikes(p_over_q: np.ndarray, rolled_m: np.ndarray, level: float,
             min_gap_m: float) -> np.ndarray:
    """Indices of strike maxima: the largest sample of each run above ``level``, runs
    closer than ``min_gap_m`` of rolling merged."""
    y = np.where(np.isfinite(p_over_q), p_over_q, -np.inf)
    idx, _ = find_peaks(np.concatenate([[-np.inf], y, [-np.inf]]), height=level)
    idx = idx - 1
    keep: list[int] = []
    for i in idx[np.argsort(-y[idx])]:
        if all(abs(rolled_m[i] - rolled_m[j]) >= min_gap_m for j in keep):
            keep.append(int(i))
    return np.sort(np.asarray(keep, dtype=np.int64))


def repeat_ratio(p_over_q: np.ndarray, rolled_m: np.ndarray, circumference_m: float,
                 spacing_tol: float) -> float:
    """1 + the weaker excess of the two strongest maxima a whole number of revolutions
    apart: max over pairs of maxima (i, k) with |d / n - 2 pi R| <= spacing_tol 2 pi R
    (d their rolling distance, n = round(d / 2 pi R) >= 1) of min(e_i, e_k); 1.0 with no
    such pair (the physics: module doc, "Per wheel").

    Parameters
    ----------
    p_over_q : (n_t,) the wheel's own P / Q, NaN where not read.
    rolled_m : (n_t,) distance rolled (m), increasing. circumference_m : 2 pi R (m).
    """
    y = np.asarray(p_over_q, dtype=float)
    hits = _strikes(y, rolled_m, 1.0, 0.25 * circumference_m)
    if hits.size < 2:
        return 1.0
    e = y[hits] - 1.0
    d = np.abs(rolled_m[hits][:, None] - rolled_m[hits][None, :])
    n = np.maximum(np.round(d / circumference_m), 1.0)
    locked = np.abs(d / n - circumference_m) <= spacing_tol * circumference_m
    np.fill_diagonal(locked, False)
    if not locked.any():
        return 1.0
    return 1.0 + float(np.minimum(e[:, None], e[None, :])[locked].max())


@dataclass(frozen=True)
class WheelId:
    """Which wheel: the axle's index in the train, its vehicle (index, RFID id), its place
    in the vehicle, and the rail."""

    axle_index: int
    vehicle_index: int
    vehicle_id: str
    vehicle_axle: int
    rail: str


def not_read(wheel: WheelId, static_load_n: float = math.nan) -> WheelResult:
    """The result of a wheel no bridge read alone: not measured (not round)."""
    nan = math.nan
    return WheelResult(wheel.axle_index, wheel.vehicle_index, wheel.vehicle_id,
                       wheel.vehicle_axle, wheel.rail, WheelClass.NOT_READ, nan,
                       static_load_n, nan, 0, nan, nan, nan, 0.0)


def detect_wheel(p_n: np.ndarray, rolled_m: np.ndarray, static_load_n: float,
                 radius_m: float, speed_mps: float, *, table: ImpactTable | None,
                 wheel: WheelId, limits: DetectionLimits = DetectionLimits(),
                 noise_n: float = 0.0, own_n: np.ndarray | None = None) -> WheelResult:
    """One wheel's `WheelResult` from its `wheel_force` row.

    The peak force, the dynamic ratio and the coverage are what the bridges read
    (``p_n``); the class, the strikes and the flat length come from the wheel's own
    evidence ``own_n`` (`wim_estimator.attribution.own_force`: without the samples a
    neighbour's strike explains; default ``p_n``).

    Parameters
    ----------
    p_n : (n_t,) the wheel's force where read (N), NaN elsewhere.
    own_n : (n_t,) the part of ``p_n`` that is the wheel's own evidence (N), NaN elsewhere.
    rolled_m : (n_t,) distance the wheel has rolled (m), increasing.
    static_load_n : Q (N) from the weighing. radius_m : wheel radius (m).
    speed_mps : speed over the zone (m/s). table : for the flat length (None = no
        length). wheel : which wheel. noise_n : 1-sigma noise of the force read (N),
        for the length's standard error.
    """
    if not (math.isfinite(static_load_n) and static_load_n > 0):
        raise ConfigError("static_load_n", f"must be finite and > 0, got {static_load_n}")
    read = np.isfinite(p_n)
    if not read.any():
        return not_read(wheel, static_load_n)
    coverage = float(read.mean())
    nan = float("nan")
    peak = float(np.nanmax(p_n))
    ratio = peak / static_load_n
    own = p_n if own_n is None else np.asarray(own_n, dtype=float)
    if own.shape != np.shape(p_n):
        raise ConfigError("own_n", f"must have the shape of p_n {np.shape(p_n)}, got {own.shape}")
    pq = own / static_load_n
    own_ratio = float(np.nanmax(pq)) if np.isfinite(pq).any() else -math.inf
    circ = 2.0 * math.pi * radius_m
    ident = (wheel.axle_index, wheel.vehicle_index, wheel.vehicle_id, wheel.vehicle_axle,
             wheel.rail)
    if (own_ratio < limits.detect_ratio(speed_mps, static_load_n)
            and (limits.repeat_excess is None
                 or repeat_ratio(pq, rolled_m, circ, limits.spacing_tol)
                 < limits.repeat_limit(speed_mps, static_load_n))):
        return WheelResult(*ident, WheelClass.ROUND, peak, static_load_n, ratio, 0, nan,
                           nan, nan, coverage)
    level = 1.0 + limits.strike_fraction * (own_ratio - 1.0)
    hits = _strikes(pq, rolled_m, level, 0.25 * circ)
    spacing = nan
    wheel_class = WheelClass.FLAT
    if hits.size >= 2:
        gaps = np.diff(rolled_m[hits])
        turns = np.maximum(np.round(gaps / circ), 1.0)
        if np.all(np.abs(gaps / turns - circ) <= limits.spacing_tol * circ):
            spacing = float((gaps / turns).mean())
        else:
            wheel_class = WheelClass.OUT_OF_ROUND
            spacing = float(gaps.mean())
    length = std = nan
    if wheel_class is WheelClass.FLAT and table is not None:
        length, std = flat_length(table, own_ratio, speed_mps, static_load_n,
                                  noise_n / static_load_n)
    return WheelResult(*ident, wheel_class, peak, static_load_n, ratio, int(hits.size),
                       spacing, length, std, coverage)


def cepstrum_statistic(p_n: np.ndarray, static_load_n: float, rate_hz: float,
                       speed_mps: float, radius_m: float) -> float:
    """Real power cepstrum of (P - Q) / Q (gaps as 0) at the quefrency of one revolution
    (largest value within +-3 %), the periodicity of a flat's strikes."""
    e = np.nan_to_num(np.asarray(p_n, dtype=float) / static_load_n - 1.0)
    if e.size < 8:
        return 0.0
    spec = np.abs(np.fft.rfft(e * np.hanning(e.size))) ** 2
    ceps = np.fft.irfft(np.log(spec + 1e-12 * spec.max() + 1e-30))
    q = (2.0 * math.pi * radius_m / speed_mps) * rate_hz
    lo, hi = int(q * 0.97), math.ceil(q * 1.03) + 1
    if hi >= ceps.size // 2:
        return 0.0
    return float(ceps[lo:hi].max())


def wavelet_statistic(p_n: np.ndarray, static_load_n: float, rate_hz: float,
                      widths_s: Sequence[float] = (0.5e-3, 1e-3, 2e-3, 4e-3)) -> float:
    """Largest Mexican-hat (Ricker) wavelet coefficient of P / Q (gaps as 1) over the
    impact scales ``widths_s`` (s), each wavelet normalised to unit energy."""
    e = np.nan_to_num(np.asarray(p_n, dtype=float) / static_load_n - 1.0)
    best = 0.0
    for w in widths_s:
        a = w * rate_hz
        n = int(min(10 * a, e.size)) | 1
        t = np.arange(n) - n // 2
        psi = (1 - (t / a) ** 2) * np.exp(-0.5 * (t / a) ** 2)
        psi /= np.sqrt((psi**2).sum())
        if e.size >= n:
            best = max(best, float(np.convolve(e, psi, mode="same").max()))
    return best
