"""Each wheel of a weighed passage from the site's impact channels (rail shear bridges).

The stream ``wim/rail_strain/raw`` (``SiteInfo.impacts``: one channel per bridge, the
difference of the web shear strains at its two gauges) is held by a `StrainBuffer`:
blocks on a grid of the bridges' rate, float32 (the strains are ~1e-4 with noise
~1e-6: float32's 6e-8 relative step loses nothing), at most ``max_hold_s`` of the
latest samples (memory: n_bridges x rate x 4 B x max_hold_s; 40 bridges at 10 kHz
and the default 120 s: 192 MB at most), so a stream nobody asks for costs a bounded
amount. The strain stream does not go through the load cells' `StreamSequencer`: its
blocks are placed by their own stamps on their own grid and only cut by a passage's
window, so their order against detections does not matter; a block that repeats held
samples is a duplicate (dropped), one older than the hold is stale (refused), and a
restart of the stream's clock (`StreamRestart`) clears the buffer.

`passage_wheels` turns the window of one passage into its per-wheel results, with the
weighing's axle motion and static wheel loads: per rail and per axle, the samples of
the axle's crossing of the bridges (plus a pad for the filters), each bridge tared by
its median while no wheel is over it, `wim_estimator.impacts.bridge_forces` (the rail's
damping law inverted), `wheel_force` (where the wheel is alone in a bridge) and
`detect_wheel` (class, strikes, flat length from `default_table`) on each wheel's own
evidence (`wim_estimator.attribution.own_force`, over every read wheel of both rails
at once: a strike echoed by a neighbour is the striking wheel's). Samples that never
arrived are NaN and read nothing: a wheel no bridge read is ``not_read``.

A train's wheels are judged only when their bridges read them plausibly: a round
wheel's peak over the bridges is its static load plus a little (dynamic ratio 0.92-2.1
for every round wheel of the flats campaign, 2200 wagons, 5-40 m/s, FRA classes 5 and
6; a wagon's median 0.99-1.93), so a train whose read wheels' median ratio lies
outside `PLAUSIBLE_MEDIAN_RATIO` has bridges of the wrong sign or scale, or a strain
clock far off the counter's (bridges wired the wrong way gave every wheel of flat-1,
the flat one too, "round" at -0.7): ``impact_status`` ``failed``, never "round".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from wim_estimator.attribution import ShakeRule, WheelTrace, own_force
from wim_estimator.errors import ConfigError, EstimatorError
from wim_estimator.grid import first_index_at, grid_index, grid_stamp, overlaps, paste
from wim_estimator.impacts import (
    CribBridge,
    DetectionLimits,
    ImpactSite,
    ImpactTable,
    WheelId,
    bridge_forces_of,
    default_table,
    detect_wheel,
    not_read,
    wheel_force,
)
from wim_estimator.kinematics import AxleKinematics, TrainLayout
from wim_model.track import TrackParams
from wim_model.vehicles import catalogue_vehicle
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import ImpactChannels, PassageReport, SampleBlock, SiteInfo, WheelResult
from wim_msgs_py.vocabulary import ImpactStatus

if TYPE_CHECKING:  # passage.py imports this module for StrainWindow
    from wim_estimator.passage import Passage

__all__ = ["StrainBuffer", "StrainStats", "StrainWindow", "WheelConfig", "is_strain_block",
           "passage_wheels", "with_strain"]

MAX_STRAIN_BLOCK_S = 1.0  # a strain block longer than this is refused before it is read
DEFAULT_RADIUS_M = 0.46  # a wheel's nominal radius when the RFID type does not say
FILTER_PAD_S = 0.05  # samples kept each side of an axle's crossing for the filters
PROCESSING_BANDWIDTH_HZ = 1500.0  # the detector's low-pass, at most (`ImpactSite`)


@dataclass(frozen=True, eq=False)
class StrainWindow:
    """The impact channels over one window: sample k at ``t0_ns + k / rate_hz``;
    ``data`` (n_bridges, n_samples) float32 in ``channels`` order, NaN where no block came."""

    t0_ns: int
    rate_hz: float
    channels: tuple[str, ...]
    data: np.ndarray

    @property
    def n_samples(self) -> int:
        return int(self.data.shape[1])


@dataclass(frozen=True)
class StrainStats:
    """Counters of the strain buffer (for /diagnostics)."""

    blocks_accepted: int = 0
    blocks_rejected: int = 0
    blocks_duplicate: int = 0
    blocks_stale: int = 0
    samples_dropped_old: int = 0
    held_samples: int = 0
    last_rejection: str = ""


class StrainBuffer:
    """The latest ``max_hold_s`` of the impact channels (module doc)."""

    def __init__(self, impacts: ImpactChannels, max_hold_s: float = 120.0) -> None:
        if not (math.isfinite(max_hold_s) and max_hold_s > 0):
            raise ConfigError("strain.max_hold_s", f"must be finite and > 0, got {max_hold_s}")
        self.impacts = impacts
        self.rate_hz = float(impacts.sample_rate_hz)
        self.channels = impacts.channel_names
        self.max_samples = max(1, round(max_hold_s * self.rate_hz))
        self._grid0_ns: int | None = None
        self._blocks: list[tuple[int, np.ndarray]] = []  # (first grid index, data), by index
        self._stats = dict(StrainStats().__dict__)

    @property
    def stats(self) -> StrainStats:
        return StrainStats(**{**self._stats, "held_samples": self.n_held})

    @property
    def n_held(self) -> int:
        return sum(b.shape[1] for _, b in self._blocks)

    def add(self, block: SampleBlock) -> None:
        """Hold one block of ``wim/rail_strain/raw``.

        Raises
        ------
        RecordError
            (``block.channels``, ``block.rate_hz``, ``block.stamp_ns``) when it does not
            fit the site's impact channels or is older than the hold; counted, nothing
            changes.
        """
        try:
            data = block.data_for(self.channels, self.rate_hz)
            if self._grid0_ns is None:
                self._grid0_ns = block.stamp_ns
            k0 = self._index(block.stamp_ns)
            if self._blocks and k0 + data.shape[1] <= self._end_k() - self.max_samples:
                self._stats["blocks_stale"] += 1
                raise RecordError("block.stamp_ns", f"{block.stamp_ns} ns is older than the "
                                  f"strain buffer holds ({self.max_samples / self.rate_hz:g} s)")
        except RecordError as exc:
            self._stats["blocks_rejected"] += 1
            self._stats["last_rejection"] = str(exc)
            raise
        n = data.shape[1]
        if overlaps(self._blocks, k0, n):
            self._stats["blocks_duplicate"] += 1
            return
        self._stats["blocks_accepted"] += 1
        self._blocks.append((k0, data.astype(np.float32)))
        self._blocks.sort(key=lambda b: b[0])
        self._trim(self._end_k() - self.max_samples)

    def window(self, start_ns: int, end_ns: int) -> StrainWindow | None:
        """The samples of [start_ns, end_ns) on the grid, NaN where missing; None when the
        buffer holds none of them."""
        if self._grid0_ns is None or end_ns <= start_ns:
            return None
        k_a = self._first_k_at(start_ns)
        k_b = max(k_a, self._first_k_at(end_ns))
        data = np.full((len(self.channels), k_b - k_a), np.nan, dtype=np.float32)
        if not paste(self._blocks, k_a, data).any():
            return None
        return StrainWindow(self._stamp(k_a), self.rate_hz, self.channels, data)

    def data_end_ns(self) -> int | None:
        """End of the latest samples held (ns)."""
        return None if not self._blocks else self._stamp(self._end_k())

    def forget_before(self, stamp_ns: int) -> None:
        """Drop the samples before ``stamp_ns`` (no passage needs them any more)."""
        if self._grid0_ns is not None:
            self._trim(self._first_k_at(stamp_ns))

    def restart(self) -> None:
        """The stream's clock went back: forget everything held."""
        self._blocks.clear()
        self._grid0_ns = None

    def _end_k(self) -> int:
        return max((k + b.shape[1] for k, b in self._blocks), default=0)

    def _trim(self, horizon_k: int) -> None:
        kept = []
        for k0, b in self._blocks:
            if k0 + b.shape[1] <= horizon_k:
                self._stats["samples_dropped_old"] += b.shape[1]
            elif k0 < horizon_k:
                self._stats["samples_dropped_old"] += horizon_k - k0
                kept.append((horizon_k, b[:, horizon_k - k0:]))
            else:
                kept.append((k0, b))
        self._blocks = kept

    def _first_k_at(self, stamp_ns: int) -> int:
        assert self._grid0_ns is not None
        return first_index_at(stamp_ns, self._grid0_ns, self.rate_hz)

    def _index(self, stamp_ns: int) -> int:
        assert self._grid0_ns is not None
        return grid_index(stamp_ns, self._grid0_ns, self.rate_hz)

    def _stamp(self, k: int) -> int:
        assert self._grid0_ns is not None
        return grid_stamp(k, self._grid0_ns, self.rate_hz)


def is_strain_block(record: object, impacts: ImpactChannels | None) -> bool:
    """Whether ``record`` is a block of the impact channels (their names are their own)."""
    return (impacts is not None and isinstance(record, SampleBlock)
            and set(record.channels) == set(impacts.channel_names))


def with_strain(passages: list[Passage], strain: StrainBuffer | None) -> list[Passage]:
    """The passages, each with its window of the strain buffer (unchanged without one)."""
    if strain is None:
        return passages
    return [replace(p, strain=strain.window(p.start_ns, p.end_ns)) for p in passages]


@dataclass(frozen=True)
class WheelConfig:
    """How the wheels are judged: the round-wheel limits, the rule that gives a strike to
    the wheel it is its own (`wim_estimator.attribution`) and the flat-length table
    (None: the shipped one, computed on the ``paper`` track)."""

    limits: DetectionLimits = field(default_factory=DetectionLimits)
    shake: ShakeRule = field(default_factory=ShakeRule)
    table: ImpactTable | None = None


def impact_site(site: SiteInfo, rail: str) -> ImpactSite:
    """The bridges of ``rail`` and how to read them: the rail's section (I t G / Q) and
    damping from the site's track, the declared rate, the processing bandwidth no higher
    than the declared one."""
    imp = site.impacts
    if imp is None or not imp.on_rail(rail):
        raise ConfigError("site.impacts", f"no shear bridge on rail {rail!r}")
    r = TrackParams.for_site(site).rail
    return ImpactSite(
        bridges=tuple(CribBridge(b.x_a_m, b.x_b_m) for b in imp.on_rail(rail)),
        shear_n_per_strain=r.I_m4 * r.web_thickness_m * r.G_pa / r.first_moment_m3,
        rail_damping_s=r.beta_s, sample_rate_hz=imp.sample_rate_hz,
        bandwidth_hz=min(PROCESSING_BANDWIDTH_HZ, imp.bandwidth_hz))


def passage_wheels(report: PassageReport, kin: AxleKinematics, layout: TrainLayout | None,
                   window: StrainWindow | None, site: SiteInfo,
                   config: WheelConfig | None = None) -> tuple[str, tuple[WheelResult, ...]]:
    """(``impact_status``, ``wheels``) of a weighed report (module doc).

    ``kin`` is the axle motion the weighing fitted (time origin ``kin.t0_ns``), ``layout``
    the RFID layout (vehicle ids and types), ``window`` the impact channels over the
    passage (None: none arrived).
    """
    if site.impacts is None:
        return ImpactStatus.NO_IMPACT_CHANNELS, ()
    if window is None or not np.isfinite(window.data).any():
        return ImpactStatus.NO_STRAIN_DATA, ()
    cfg = config or WheelConfig()
    table = cfg.table if cfg.table is not None else default_table()
    ids = _wheel_ids(report)
    radius = _radii(report, layout)
    rails = [r for r in ("left", "right") if site.impacts.on_rail(r)]
    per_rail = {rail: _rail_wheels(report, kin, window, site, rail, ids, radius)
                for rail in rails}
    read = [w for rail in rails for w in per_rail[rail] if isinstance(w, _ReadWheel)]
    own = own_force([w.trace for w in read], window.rate_hz, cfg.shake)
    judged = {id(w): detect_wheel(w.trace.force_n, w.rolled_m, w.trace.static_load_n,
                                  w.trace.radius_m, w.trace.speed_mps, table=table,
                                  wheel=w.wheel, limits=cfg.limits, own_n=o)
              for w, o in zip(read, own, strict=True)}
    lo, hi = PLAUSIBLE_MEDIAN_RATIO
    median = float(np.median([judged[id(w)].dynamic_ratio for w in read])) if read else lo
    if not lo <= median <= hi:  # (no wheel read: nothing to doubt)
        raise EstimatorError(
            f"the read wheels' median dynamic ratio {median:.2f} is outside [{lo:g}, {hi:g}]: "
            "bridges of the wrong sign or scale, or a strain clock off the counter's")
    out: list[WheelResult] = []
    for i in range(len(report.axles)):
        out += [judged.get(id(w), w) for w in (per_rail[rail][i] for rail in rails)]
    return ImpactStatus.MEASURED, tuple(out)


PLAUSIBLE_MEDIAN_RATIO = (0.8, 3.0)
"""The band of a train's read wheels' median dynamic ratio (peak / static) within which
its bridges are believed (module doc)."""


@dataclass(frozen=True, eq=False)
class _ReadWheel:
    """A wheel some bridge read, before it is judged: its force on the passage's strain
    grid and how far it rolled at each of those samples (m)."""

    wheel: WheelId
    trace: WheelTrace
    rolled_m: np.ndarray


def _wheel_ids(report: PassageReport) -> list[tuple[int, str, int]]:
    """Per axle: (vehicle index, RFID id, place within the vehicle)."""
    vids = {v.index: v.vehicle_id for v in report.vehicles}
    seen: dict[int, int] = {}
    out = []
    for a in report.axles:
        j = seen[a.vehicle_index] = seen.get(a.vehicle_index, -1) + 1
        out.append((a.vehicle_index, vids.get(a.vehicle_index, ""), j))
    return out


def _radii(report: PassageReport, layout: TrainLayout | None) -> np.ndarray:
    """Each axle's wheel radius from its RFID vehicle type (the catalogue), else 0.46 m."""
    types = layout.vehicle_types if layout is not None else ()
    out = np.full(len(report.axles), DEFAULT_RADIUS_M)
    for i, a in enumerate(report.axles):
        veh = catalogue_vehicle(types[a.vehicle_index]) if a.vehicle_index < len(types) else None
        if veh is not None:
            out[i] = veh.wheel_radius_m
    return out


def _static_wheel_n(report: PassageReport, i: int, rail: str) -> float:
    a = report.axles[i]
    wheel = a.left_n if rail == "left" else a.right_n
    return float(wheel) if wheel is not None else 0.5 * a.load_n


def _rail_wheels(report: PassageReport, kin: AxleKinematics, window: StrainWindow,
                 site: SiteInfo, rail: str, ids: Sequence[tuple[int, str, int]],
                 radius: np.ndarray) -> list[WheelResult | _ReadWheel]:
    """Every wheel of one rail, axle by axle over the samples of its crossing: read (to
    be judged with the others, `own_force`) or not."""
    isite = impact_site(site, rail)
    rows = [window.channels.index(b.name) for b in site.impacts.on_rail(rail)]
    strain = window.data[rows].astype(np.float64)
    t0_s = (window.t0_ns - kin.t0_ns) * 1e-9
    rate = window.rate_hz
    x_lo, x_hi = isite.zone_m
    x_mid = 0.5 * (x_lo + x_hi)
    t_in, t_out = kin.time_at_s(x_lo - 0.5), kin.time_at_s(x_hi + 0.5)
    speeds = kin.axle_speeds_mps(x_mid)
    pad = round(FILTER_PAD_S * rate)
    out: list[WheelResult | _ReadWheel] = []
    for i in range(kin.n_axles):
        vi, vid, j = ids[i]
        wid = WheelId(i, vi, vid, j, rail)
        q = _static_wheel_n(report, i, rail)
        if not (math.isfinite(q) and q > 0 and math.isfinite(t_in[i])
                and math.isfinite(t_out[i]) and speeds[i] > 0):
            out.append(not_read(wid, q if math.isfinite(q) and q > 0 else math.nan))
            continue
        k_a = max(0, math.floor((t_in[i] - t0_s) * rate) - pad)
        k_b = min(window.n_samples, math.ceil((t_out[i] - t0_s) * rate) + pad)
        if k_b - k_a < 2 * pad + 2:
            out.append(not_read(wid, q))
            continue
        t = t0_s + np.arange(k_a, k_b) / rate
        x = kin.x_m(t)  # (n_axles, n): the others decide where this wheel is alone
        d = _tared(strain[:, k_a:k_b], x, isite)
        missing = ~np.isfinite(d)
        forces = bridge_forces_of(isite, np.where(missing, 0.0, d), float(speeds[i]))
        forces[_dilate(missing, pad)] = np.nan  # the filters smeared the gaps
        p = wheel_force(isite, forces, x)[i]
        if not np.isfinite(p).any():
            out.append(not_read(wid, q))
            continue
        out.append(_ReadWheel(wid, WheelTrace(k_a, p, q, float(kin.offsets_m[i]),
                                              float(speeds[i]), float(radius[i])),
                              x[i] - x[i, 0]))
    return out


def _tared(d: np.ndarray, x: np.ndarray, isite: ImpactSite) -> np.ndarray:
    """Each bridge's samples less its median while no wheel is within 0.5 m of it (the
    bridge's zero; nothing subtracted when a wheel is always near)."""
    out = d.copy()
    for b, br in enumerate(isite.bridges):
        quiet = ~np.any((x > br.x_a_m - 0.5) & (x < br.x_b_m + 0.5), axis=0)
        quiet &= np.isfinite(d[b])
        if quiet.sum() >= 10:
            out[b] -= np.median(d[b, quiet])
    return out


def _dilate(mask: np.ndarray, n: int) -> np.ndarray:
    """``mask`` (n_rows, n_t) grown by ``n`` samples each way along time."""
    if not mask.any():
        return mask
    kernel = np.ones(2 * n + 1)
    grown = np.stack([np.convolve(m.astype(float), kernel, mode="same") > 0 for m in mask])
    return grown
