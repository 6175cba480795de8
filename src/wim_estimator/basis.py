"""The influence basis [f*] of seed eq. 9, tabulated over position and speed, cached on disk.

``f*_j(x, v)`` is what channel j records (after the sensor's G(s) and the
conditioning filter) when a unit force moving at speed v is at ``x`` metres past
the channel (``x = x_load - x_j``). It is computed from the NOMINAL track model
(``wim_model.track.build_track(TrackParams.for_site(site))``, unperturbed) with the
simulator's own moving-load solver and sensor model (DESIGN principle 5).

Why a speed grid: damping, the sleeper mass and above all G(s) make the
response lag the load by a time tau, i.e. by a distance v*tau, so f* depends on
v. A grid of speeds (default every 2.5 m/s over 2.5-50 m/s), linearly
interpolated in v, keeps the per-passage cost to a table look-up and lets one
cache serve every train; the interpolation error is far below the noise
(measured in tests/test_basis.py and docs/estimator.md).

Why this table is fine-grained in x: each grid speed is simulated at a time
step that is an integer fraction of the sample period, the continuous-time
G(s) is applied on that fine grid, then the digital conditioning filter is
applied to every sampling phase separately at the site rate, exactly as the
real chain samples and filters. Interleaving the phases gives the sampled and
filtered response at a position resolution of ``v * dt_fine``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, TypeVar

import numpy as np
import scipy.sparse as sp

from wim_estimator.conditioning import apply_filter_spec
from wim_model.sensor import apply_bandwidth
from wim_model.simulate import Probes, moving_unit_load_response
from wim_model.track import TrackModel, TrackParams, build_track
from wim_msgs_py import progress
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import FilterSpec, SensorDynamics

BASIS_VERSION = "2"
DEFAULT_SPEEDS_MPS = tuple(2.5 * k for k in range(1, 21))  # 2.5 ... 50 m/s
DEFAULT_X_RANGE_M = (-7.0, 9.0)  # behind the channel (-) to past it (+, the lag side)
DEFAULT_DX_M = 0.01
T = TypeVar("T")


@dataclass(frozen=True, eq=False)
class Basis:
    """Tabulated influence functions of every channel.

    Attributes
    ----------
    channel_x_m : (n_ch,) channel positions, site frame (m).
    x0_m, dx_m : the position grid ``x0_m + dx_m * arange(n_x)`` of the load
        relative to the channel (m).
    speed_mps : (n_v,) increasing speed grid (m/s); one speed means "exact".
    values : (n_v, n_ch, n_x) response per unit load (channel unit per N).
    key : hash of the configuration the table was computed from.
    calibrated : True when the values were corrected from reference passages of
        known loads (the site's sensitivities are then known, not nominal).
    """

    channel_x_m: np.ndarray
    x0_m: float
    dx_m: float
    speed_mps: np.ndarray
    values: np.ndarray
    key: str = ""
    calibrated: bool = False

    def __post_init__(self) -> None:
        vals = np.asarray(self.values, dtype=np.float64)
        spd = np.atleast_1d(np.asarray(self.speed_mps, dtype=np.float64))
        chx = np.atleast_1d(np.asarray(self.channel_x_m, dtype=np.float64))
        if vals.ndim != 3 or vals.shape[:2] != (spd.size, chx.size):
            raise RecordError(
                "basis.values", f"must be (n_speeds, n_channels, n_x), got {vals.shape}"
            )
        if np.any(np.diff(spd) <= 0):
            raise RecordError("basis.speed_mps", "must increase")
        if not self.dx_m > 0:
            raise RecordError("basis.dx_m", "must be > 0")
        object.__setattr__(self, "values", vals)
        object.__setattr__(self, "speed_mps", spd)
        object.__setattr__(self, "channel_x_m", chx)

    @property
    def n_channels(self) -> int:
        return int(self.channel_x_m.size)

    @property
    def x_rel_m(self) -> np.ndarray:
        """(n_x,) load position relative to the channel of each table column (m)."""
        return self.x0_m + self.dx_m * np.arange(self.values.shape[2])

    @property
    def support_m(self) -> tuple[float, float]:
        """(lo, hi): the relative positions (m) outside of which the table is zero."""
        return self.x0_m, self.x0_m + self.dx_m * (self.values.shape[2] - 1)

    def at_speed(self, speed_mps: float) -> np.ndarray:
        """(n_ch, n_x) table linearly interpolated in speed (clamped to the grid)."""
        return interp_in_speed(self.speed_mps, self.values, speed_mps)

    def evaluate(self, x_rel_m: np.ndarray, speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
        """f*_j(x_rel, v) and its x-derivative for every channel: (n_ch, n) -> two (n_ch, n).

        Linear interpolation in x; the derivative is that of the interpolant.
        """
        table = self.at_speed(speed_mps)
        u = (np.asarray(x_rel_m, dtype=np.float64) - self.x0_m) / self.dx_m
        n_x = table.shape[1]
        i0 = np.floor(u).astype(np.int64)
        inside = (i0 >= 0) & (i0 < n_x - 1)
        i0 = np.clip(i0, 0, n_x - 2)
        w = u - i0
        rows = np.arange(table.shape[0])[:, None]
        t0, t1 = table[rows, i0], table[rows, i0 + 1]
        value = np.where(inside, t0 + w * (t1 - t0), 0.0)
        slope = np.where(inside, (t1 - t0) / self.dx_m, 0.0)
        return value, slope

    def windows(
        self, axle_x_m: np.ndarray | AxlePositions, axle_speed_mps: np.ndarray
    ) -> Windows:
        """[f*] (seed eq. 9) and d[f*]/dx as one dense block per axle over its sample window.

        Parameters
        ----------
        axle_x_m : (n_axles, n_s) position of every axle at every sample time
            (m, site frame, monotone in time), or an `AxlePositions` (e.g.
            `RigidAxles`, which costs O(n_axles + n_s) memory instead).
        axle_speed_mps : (n_axles,) speed at which each axle's column is
            interpolated (m/s).

        Axle i touches the channels only while it is within the table's support
        of one of them: samples [k0_i, k1_i), a few metres of travel, so the
        blocks hold O(n_axles) numbers whatever the train length.
        """
        pos = as_positions(axle_x_m)
        lo, hi = self.support_m
        x_min = self.channel_x_m.min() + lo
        x_max = self.channel_x_m.max() + hi
        k0 = np.zeros(pos.n_axles, dtype=np.int64)
        k1 = np.zeros(pos.n_axles, dtype=np.int64)
        vals, slopes, xs = [], [], []
        for i in range(pos.n_axles):
            k0[i], k1[i], xi = pos.segment(i, x_min, x_max)
            f, d = self.evaluate(xi[None, :] - self.channel_x_m[:, None],
                                 float(axle_speed_mps[i]))
            vals.append(f)
            slopes.append(d)
            xs.append(xi)
        return Windows(self.n_channels, pos.n_samples, k0, k1, tuple(vals), tuple(slopes),
                       tuple(xs))

    def design(
        self, axle_x_m: np.ndarray | AxlePositions, axle_speed_mps: np.ndarray
    ) -> tuple[sp.csc_matrix, sp.csc_matrix]:
        """Sparse [f*] and d[f*]/dx: rows ``j * n_s + k``, one column per axle (`windows`)."""
        return self.windows(axle_x_m, axle_speed_mps).sparse()

    def with_values(self, values: np.ndarray, key: str, *, calibrated: bool = True) -> Basis:
        """The same grid with other values (by default a site-calibrated correction)."""
        return Basis(self.channel_x_m, self.x0_m, self.dx_m, self.speed_mps, values, key,
                     calibrated)


def interp_in_speed(speed_mps: np.ndarray, tables: np.ndarray, speed: float) -> np.ndarray:
    """``tables[k]`` is at grid speed ``speed_mps[k]`` (increasing): the table at
    ``speed``, linearly interpolated, clamped to the grid's ends."""
    if speed_mps.size == 1 or speed <= speed_mps[0]:
        return tables[0]
    if speed >= speed_mps[-1]:
        return tables[-1]
    i = int(np.searchsorted(speed_mps, speed)) - 1
    w = (speed - speed_mps[i]) / (speed_mps[i + 1] - speed_mps[i])
    return (1.0 - w) * tables[i] + w * tables[i + 1]


@dataclass(frozen=True, eq=False)
class Windows:
    """[f*] of one passage as per-axle blocks (see `Basis.windows`).

    Attributes
    ----------
    n_channels, n_samples : size of the passage.
    k0, k1 : (n_axles,) sample window [k0_i, k1_i) of each axle.
    values, slopes : per axle (n_ch, k1_i - k0_i) f* and df*/dx.
    x_m : per axle (k1_i - k0_i,) its positions over the window (m).
    """

    n_channels: int
    n_samples: int
    k0: np.ndarray
    k1: np.ndarray
    values: tuple[np.ndarray, ...]
    slopes: tuple[np.ndarray, ...]
    x_m: tuple[np.ndarray, ...]

    @property
    def n_axles(self) -> int:
        return int(self.k0.size)

    def combine(self, a: np.ndarray, *, slope: bool = False,
                weight_x: float | None = None) -> np.ndarray:
        """(n_ch, n_s) sum_i a_i f*_i (or df*/dx, times (x_i - weight_x) when given)."""
        out = np.zeros((self.n_channels, self.n_samples))
        blocks = self.slopes if slope else self.values
        for i in range(self.n_axles):
            blk = blocks[i] * a[i]
            if weight_x is not None:
                blk = blk * (self.x_m[i] - weight_x)[None, :]
            out[:, self.k0[i] : self.k1[i]] += blk
        return out

    def sparse(self) -> tuple[sp.csc_matrix, sp.csc_matrix]:
        """(F, D) as CSC matrices with rows ``j * n_s + k`` (zeros dropped)."""
        rows, vals, slopes = [], [], []
        indptr = np.zeros(self.n_axles + 1, dtype=np.int64)
        ch_rows = np.arange(self.n_channels)[:, None] * self.n_samples
        for i in range(self.n_axles):
            f, d = self.values[i], self.slopes[i]
            keep = (f != 0.0) | (d != 0.0)
            rows.append((ch_rows + np.arange(self.k0[i], self.k1[i])[None, :])[keep])
            vals.append(f[keep])
            slopes.append(d[keep])
            indptr[i + 1] = indptr[i] + rows[-1].size
        idx = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
        shape = (self.n_channels * self.n_samples, self.n_axles)
        f_all = np.concatenate(vals) if vals else np.zeros(0)
        d_all = np.concatenate(slopes) if slopes else np.zeros(0)
        return (sp.csc_matrix((f_all, idx, indptr), shape=shape),
                sp.csc_matrix((d_all, idx, indptr), shape=shape))


def _window(x: np.ndarray, lo: float, hi: float) -> tuple[int, int]:
    """Sample range [k0, k1) where a monotone position track lies in [lo, hi]."""
    if x[-1] >= x[0]:
        return int(np.searchsorted(x, lo)), int(np.searchsorted(x, hi, side="right"))
    mask = np.nonzero((x >= lo) & (x <= hi))[0]
    return (int(mask[0]), int(mask[-1]) + 1) if mask.size else (0, 0)


class AxlePositions(Protocol):
    """Where every axle is at every sample time, without necessarily storing it all."""

    @property
    def n_axles(self) -> int: ...

    @property
    def n_samples(self) -> int: ...

    def segment(self, i: int, lo: float, hi: float) -> tuple[int, int, np.ndarray]:
        """(k0, k1, x): samples [k0, k1) where axle i is in [lo, hi] m, its positions there."""
        ...

    def adjusted(self, shift_m: float, scale: float, x_c_m: float) -> AxlePositions:
        """x -> x + shift + (scale - 1) (x - x_c): a time offset and a speed error."""
        ...


@dataclass(frozen=True, eq=False)
class DenseAxles:
    """Axle positions as an (n_axles, n_s) array (m)."""

    x_m: np.ndarray

    @property
    def n_axles(self) -> int:
        return int(self.x_m.shape[0])

    @property
    def n_samples(self) -> int:
        return int(self.x_m.shape[1])

    def segment(self, i: int, lo: float, hi: float) -> tuple[int, int, np.ndarray]:
        k0, k1 = _window(self.x_m[i], lo, hi)
        return k0, k1, self.x_m[i, k0:k1]

    def adjusted(self, shift_m: float, scale: float, x_c_m: float) -> DenseAxles:
        return DenseAxles(self.x_m + shift_m + (scale - 1.0) * (self.x_m - x_c_m))


@dataclass(frozen=True, eq=False)
class RigidAxles:
    """A rigid train: axle i is at ``x_ref_m[k] - offsets_m[i]`` at sample k (m).

    ``x_ref_m`` (n_s,) is a reference point's track (increasing), ``offsets_m``
    (n_axles,) the distances behind it, e.g. ``AxleKinematics.x_ref_m(t)`` and
    ``.offsets_m``. Memory O(n_axles + n_s): the form for long trains.
    """

    x_ref_m: np.ndarray
    offsets_m: np.ndarray

    @property
    def n_axles(self) -> int:
        return int(np.size(self.offsets_m))

    @property
    def n_samples(self) -> int:
        return int(np.size(self.x_ref_m))

    def segment(self, i: int, lo: float, hi: float) -> tuple[int, int, np.ndarray]:
        d = float(self.offsets_m[i])
        k0, k1 = _window(self.x_ref_m, lo + d, hi + d)
        return k0, k1, self.x_ref_m[k0:k1] - d

    def adjusted(self, shift_m: float, scale: float, x_c_m: float) -> RigidAxles:
        return RigidAxles(self.x_ref_m + shift_m + (scale - 1.0) * (self.x_ref_m - x_c_m),
                          np.asarray(self.offsets_m) * scale)


def as_positions(axle_x_m: np.ndarray | AxlePositions) -> AxlePositions:
    """An `AxlePositions` from an (n_axles, n_s) array or one already."""
    if isinstance(axle_x_m, (DenseAxles, RigidAxles)):
        return axle_x_m
    arr = np.asarray(axle_x_m, dtype=np.float64)
    if arr.ndim != 2:
        raise RecordError("axle_x_m", f"must be (n_axles, n_samples), got {arr.shape}")
    return DenseAxles(arr)


# --- the configuration, its key and the disk cache ---------------------------------------


@dataclass(frozen=True)
class BasisConfig:
    """Everything the basis depends on; ``key()`` hashes it for the cache.

    ``track`` is the site's nominal track (``TrackParams.for_site``); ``filter_spec`` is the
    conditioning's ``FilterSpec`` (or ``None``: the estimator sees raw samples).
    """

    track: TrackParams
    channel_x_m: tuple[float, ...]
    sample_rate_hz: float
    sensor: SensorDynamics
    filter_spec: FilterSpec | None = None
    speeds_mps: tuple[float, ...] = DEFAULT_SPEEDS_MPS
    x_range_m: tuple[float, float] = DEFAULT_X_RANGE_M
    dx_m: float = DEFAULT_DX_M
    rail: str = "left"

    def __post_init__(self) -> None:
        if self.filter_spec is not None and self.filter_spec.is_identity:
            object.__setattr__(self, "filter_spec", None)  # one key for "no filter"
        if not self.channel_x_m:
            raise RecordError("basis.channel_x_m", "needs at least one channel")
        if not self.sample_rate_hz > 0:
            raise RecordError("basis.sample_rate_hz", "must be > 0")
        if not self.speeds_mps or min(self.speeds_mps) <= 0:
            raise RecordError("basis.speeds_mps", "must be a non-empty list of speeds > 0")

    def key(self) -> str:
        doc = {  # the track by its physical values: a preset and its values share a key
            "version": BASIS_VERSION,
            "track": _jsonable(self.track),
            "channels": [round(x, 9) for x in self.channel_x_m],
            "rate": self.sample_rate_hz,
            "sensor": _jsonable(self.sensor),
            "filter": _jsonable(self.filter_spec),
            "speeds": list(self.speeds_mps),
            "x_range": list(self.x_range_m),
            "dx": self.dx_m,
            "rail": self.rail,
        }
        text = json.dumps(doc, sort_keys=True, default=repr)
        return hashlib.sha256(text.encode()).hexdigest()[:20]


def _jsonable(obj: object) -> object:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {"__type__": type(obj).__name__, **_jsonable(dataclasses.asdict(obj))}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return obj


def cache_dir() -> Path:
    """``$WIM_CACHE_DIR`` or ``~/.cache/wim``."""
    return Path(os.environ.get("WIM_CACHE_DIR") or Path.home() / ".cache" / "wim")


def save_basis(basis: Basis, path: Path) -> None:
    save_npz(path, channel_x_m=basis.channel_x_m, grid=np.array([basis.x0_m, basis.dx_m]),
             speed_mps=basis.speed_mps, values=basis.values, key=np.array(basis.key))


def save_npz(path: Path, **arrays: np.ndarray) -> None:
    """``np.savez`` to ``path`` through a temporary file and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)  # atomic: two processes never read half a file


def load_basis(path: Path) -> Basis:
    try:
        with np.load(path) as z:
            x0, dx = (float(v) for v in z["grid"])
            return Basis(z["channel_x_m"], x0, dx, z["speed_mps"], z["values"], str(z["key"]))
    except (OSError, KeyError, ValueError) as exc:
        raise RecordError(str(path), f"not a readable basis file ({exc})") from exc


_MEMO: dict[str, object] = {}  # this process's tables: one disk read per configuration


def cached(path: Path, key: str, compute: Callable[[], T], load: Callable[[Path], T],
           save: Callable[[T, Path], None]) -> T:
    """A table keyed by ``key``: from memory, else from ``path``, else computed and stored.

    ``load(path)`` must return an object with a ``key`` attribute (a stale or
    damaged file is recomputed).
    """
    if key in _MEMO:
        return _MEMO[key]  # type: ignore[return-value]
    if path.exists():
        try:
            obj = load(path)
            if obj.key == key:  # type: ignore[attr-defined]
                _MEMO[key] = obj
                return obj
        except RecordError:
            pass  # a damaged cache entry is recomputed
    obj = compute()
    save(obj, path)
    _MEMO[key] = obj
    return obj


def get_basis(config: BasisConfig, *, cache: Path | None = None) -> Basis:
    """The basis for ``config``: from the disk cache when present, else computed and stored."""
    key = config.key()
    path = (cache or cache_dir()) / f"basis-{key}.npz"
    return cached(path, key, lambda: compute_basis(config), load_basis, save_basis)


# --- the computation from the nominal track ----------------------------------------------


def sensor_chain(
    config: BasisConfig,
) -> Callable[[np.ndarray, float], np.ndarray]:
    """The signal path after the physics: G(s) on a fine grid, sampling, digital filter.

    Returns ``chain(series, dt_fine_s) -> series``, ``series`` (n, n_t) on a time
    grid whose step divides the sample period; the output is the sampled and
    filtered response at every fine time (each sampling phase filtered at the
    site rate), so the position resolution of the table is kept.
    """
    def chain(series: np.ndarray, dt_fine_s: float) -> np.ndarray:
        out = apply_bandwidth(np.asarray(series, dtype=np.float64), dt_fine_s, config.sensor)
        if config.filter_spec is None:
            return out
        m = max(1, round(1.0 / (config.sample_rate_hz * dt_fine_s)))
        filtered = np.empty_like(out)
        for phase in range(m):
            filtered[:, phase::m] = apply_filter_spec(
                out[:, phase::m], config.filter_spec, config.sample_rate_hz
            )
        return filtered

    return chain


def fine_step_s(config: BasisConfig, speed_mps: float) -> float:
    """A time step dividing the sample period with ``v * dt <= dx`` (at most 1/rate)."""
    dt = 1.0 / config.sample_rate_hz
    m = max(1, int(np.ceil(speed_mps * dt / config.dx_m)))
    return dt / m


def position_grid(config: BasisConfig) -> np.ndarray:
    """(n_x,) relative positions of the table columns (m)."""
    lo, hi = config.x_range_m
    return np.arange(round((hi - lo) / config.dx_m) + 1) * config.dx_m + lo


def through_chain(shapes: np.ndarray, config: BasisConfig) -> np.ndarray:
    """What the sensor chain records of quasi-static shapes travelling at each grid speed.

    Parameters
    ----------
    shapes : (n_m, n_x) functions of the relative position on `position_grid`
        (channel unit per N), zero at both ends.

    Returns
    -------
    (n_v, n_m, n_x): each shape passed through G(s) and the filter at every grid
    speed, tabulated on the same grid (the form of ``Basis.values``).
    """
    grid = position_grid(config)
    chain = sensor_chain(config)
    out = np.empty((len(config.speeds_mps), shapes.shape[0], grid.size))
    for iv, v in enumerate(config.speeds_mps):
        dt = fine_step_s(config, v)
        x_t = grid[0] + v * dt * np.arange(int((grid[-1] - grid[0]) / (v * dt)) + 1)
        series = np.stack([np.interp(x_t, grid, f) for f in shapes])
        rec = chain(series, dt)
        out[iv] = np.stack([np.interp(grid, x_t, r, right=0.0) for r in rec])
    return out


def tabulate(track: TrackModel, probe_x_m: np.ndarray, config: BasisConfig,
             label: str = "basis") -> np.ndarray:
    """(n_v, n_p, n_x): what load cells at ``probe_x_m`` record of a unit load crossing
    ``track``, at every grid speed, on `position_grid` relative to each probe
    (a progress bar named ``label`` when a command shows them)."""
    probes = np.asarray(probe_x_m, dtype=np.float64)
    lo, hi = config.x_range_m
    grid = position_grid(config)
    chain = sensor_chain(config)
    values = np.empty((len(config.speeds_mps), probes.size, grid.size))
    for iv, v in progress.steps(enumerate(config.speeds_mps), f"{label} ({config.rail} rail)",
                                total=len(config.speeds_mps)):
        dt = fine_step_s(config, v)
        x_load, resp = unit_response(track, v, probes, dt)
        out = chain(resp, dt)
        for j, xj in enumerate(probes):
            values[iv, j] = np.interp(grid, x_load - xj, out[j], left=0.0, right=0.0)
        # the table ends where the response has died out: taper the last 2% to 0 so
        # the truncation is continuous (it is ~1e-4 of the peak there)
        taper = np.minimum(1.0, np.minimum(grid - lo, hi - grid) / (0.02 * (hi - lo)))
        values[iv] *= taper
    return values


def compute_basis(config: BasisConfig) -> Basis:
    """Simulate a unit load over the nominal track at every grid speed and tabulate."""
    chx = np.asarray(config.channel_x_m, dtype=np.float64)
    values = tabulate(build_track(config.track), chx, config)
    return Basis(chx, config.x_range_m[0], config.dx_m, np.array(config.speeds_mps), values,
                 config.key())


def unit_response(
    track: TrackModel, speed_mps: float, channel_x_m: np.ndarray, dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """One unit force crossing the whole modelled rail at constant speed (model (a)).

    Returns ``x_load`` (n_t,) the force's position (m) and ``force`` (n_ch, n_t)
    the load-cell force of every channel per N of load, from the simulator's
    own `moving_unit_load_response` (the line at rest before the force enters).
    """
    resp = moving_unit_load_response(
        track, speed_mps, Probes(sleeper_x_m=tuple(float(x) for x in channel_x_m)), dt_s
    )
    return np.asarray(resp.wheel_x_m)[0], np.asarray(resp.sleeper_force_n)
