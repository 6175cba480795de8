"""The influence basis [f*] of seed eq. 9, tabulated over position and speed, cached on disk.

``f*_j(x, v)`` is what channel j records (after the sensor's G(s) and the
conditioning filter) when a unit force moving at speed v is at ``x`` metres past
the channel (``x = x_load - x_j``). It is computed from the NOMINAL track model
(``wim_sim.track.build_track(track_preset(name))``, unperturbed) with the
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

import numpy as np
import scipy.sparse as sp

from wim_estimator.conditioning import apply_filter_spec
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import FilterSpec, SensorDynamics
from wim_sim.sensors import apply_bandwidth
from wim_sim.simulate import Probes, moving_unit_load_response
from wim_sim.track import TrackModel, build_track, track_preset

BASIS_VERSION = "2"
DEFAULT_SPEEDS_MPS = tuple(2.5 * k for k in range(1, 21))  # 2.5 ... 50 m/s
DEFAULT_X_RANGE_M = (-7.0, 9.0)  # behind the channel (-) to past it (+, the lag side)
DEFAULT_DX_M = 0.01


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
    """

    channel_x_m: np.ndarray
    x0_m: float
    dx_m: float
    speed_mps: np.ndarray
    values: np.ndarray
    key: str = ""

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
        # d f / d x, used by the solver's kinematic refinement (Gauss-Newton).
        object.__setattr__(self, "_slope", np.gradient(vals, self.dx_m, axis=2))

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

    def at_speed(self, speed_mps: float, *, slope: bool = False) -> np.ndarray:
        """(n_ch, n_x) table linearly interpolated in speed (clamped to the grid)."""
        table = self._slope if slope else self.values
        spd = self.speed_mps
        if spd.size == 1 or speed_mps <= spd[0]:
            return table[0]
        if speed_mps >= spd[-1]:
            return table[-1]
        i = int(np.searchsorted(spd, speed_mps)) - 1
        w = (speed_mps - spd[i]) / (spd[i + 1] - spd[i])
        return (1.0 - w) * table[i] + w * table[i + 1]

    def evaluate(
        self, x_rel_m: np.ndarray, speed_mps: float, *, slope: bool = False
    ) -> np.ndarray:
        """f*_j(x_rel, v) for every channel: ``x_rel_m`` (n_ch, n) -> (n_ch, n)."""
        table = self.at_speed(speed_mps, slope=slope)
        return _lookup(table, (np.asarray(x_rel_m, dtype=np.float64) - self.x0_m) / self.dx_m)

    def design(
        self,
        axle_x_m: np.ndarray,
        axle_speed_mps: np.ndarray,
        *,
        slope: bool = False,
    ) -> sp.csc_matrix:
        """Sparse [f*] (seed eq. 9): rows ``j * n_s + k``, one column per axle.

        Parameters
        ----------
        axle_x_m : (n_axles, n_s) position of every axle at every sample time
            (m, site frame, increasing in time).
        axle_speed_mps : (n_axles,) speed at which each axle's column is
            interpolated (m/s).
        slope : return d f*/dx instead (for the Gauss-Newton refinement).

        Only the samples where an axle is within the support of a channel are
        stored, so the matrix has O(n_axles) non-zeros and memory.
        """
        ax = np.asarray(axle_x_m, dtype=np.float64)
        n_axles, n_s = ax.shape
        lo, hi = self.support_m
        x_min = self.channel_x_m.min() + lo
        x_max = self.channel_x_m.max() + hi
        rows, cols, vals = [], [], []
        n_ch = self.n_channels
        for i in range(n_axles):
            xi = ax[i]
            k0, k1 = _window(xi, x_min, x_max)
            if k1 <= k0:
                continue
            xr = xi[None, k0:k1] - self.channel_x_m[:, None]
            f = self.evaluate(xr, float(axle_speed_mps[i]), slope=slope)
            jj, kk = np.nonzero(f)
            rows.append(jj * n_s + kk + k0)
            cols.append(np.full(jj.size, i, dtype=np.int64))
            vals.append(f[jj, kk])
        if rows:
            r, c, v = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
        else:
            r = c = np.zeros(0, dtype=np.int64)
            v = np.zeros(0)
        return sp.csc_matrix((v, (r, c)), shape=(n_ch * n_s, n_axles))

    def with_values(self, values: np.ndarray, key: str) -> Basis:
        """The same grid with other values (e.g. a site-calibrated correction)."""
        return Basis(self.channel_x_m, self.x0_m, self.dx_m, self.speed_mps, values, key)


def _window(x: np.ndarray, lo: float, hi: float) -> tuple[int, int]:
    """Sample range [k0, k1) where a monotone position track lies in [lo, hi]."""
    if x[-1] >= x[0]:
        return int(np.searchsorted(x, lo)), int(np.searchsorted(x, hi, side="right"))
    mask = np.nonzero((x >= lo) & (x <= hi))[0]
    return (int(mask[0]), int(mask[-1]) + 1) if mask.size else (0, 0)


def _lookup(table: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Linear interpolation of each row of ``table`` at fractional indices ``u``; 0 outside."""
    n_x = table.shape[1]
    i0 = np.floor(u).astype(np.int64)
    inside = (i0 >= 0) & (i0 < n_x - 1)
    i0c = np.clip(i0, 0, n_x - 2)
    w = u - i0c
    rows = np.arange(table.shape[0])[:, None]
    out = (1.0 - w) * table[rows, i0c] + w * table[rows, i0c + 1]
    return np.where(inside, out, 0.0)


# --- the configuration, its key and the disk cache ---------------------------------------


@dataclass(frozen=True)
class BasisConfig:
    """Everything the basis depends on; ``key()`` hashes it for the cache.

    ``track_preset`` names the nominal ``wim_sim`` track; ``filter_spec`` is the
    conditioning's ``FilterSpec`` (or ``None``: the estimator sees raw samples).
    """

    track_preset: str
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
        params = track_preset(self.track_preset)
        doc = {
            "version": BASIS_VERSION,
            "track": _jsonable(params),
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
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(
        tmp,
        channel_x_m=basis.channel_x_m,
        grid=np.array([basis.x0_m, basis.dx_m]),
        speed_mps=basis.speed_mps,
        values=basis.values,
        key=np.array(basis.key),
    )
    os.replace(tmp, path)  # atomic: two processes never read half a file


def load_basis(path: Path) -> Basis:
    try:
        with np.load(path) as z:
            x0, dx = (float(v) for v in z["grid"])
            return Basis(z["channel_x_m"], x0, dx, z["speed_mps"], z["values"], str(z["key"]))
    except (OSError, KeyError, ValueError) as exc:
        raise RecordError(str(path), f"not a readable basis file ({exc})") from exc


_MEMO: dict[str, Basis] = {}  # this process's bases: one disk read per configuration


def get_basis(config: BasisConfig, *, cache: Path | None = None) -> Basis:
    """The basis for ``config``: from the disk cache when present, else computed and stored."""
    key = config.key()
    path = (cache or cache_dir()) / f"basis-{key}.npz"
    if key in _MEMO:
        return _MEMO[key]
    if path.exists():
        try:
            basis = load_basis(path)
            if basis.key == key:
                _MEMO[key] = basis
                return basis
        except RecordError:
            pass  # a damaged cache entry is recomputed
    basis = compute_basis(config)
    save_basis(basis, path)
    _MEMO[key] = basis
    return basis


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


def compute_basis(config: BasisConfig) -> Basis:
    """Simulate a unit load over the nominal track at every grid speed and tabulate."""

    from wim_sim.track import track_preset

    track = build_track(track_preset(config.track_preset))
    chx = np.asarray(config.channel_x_m, dtype=np.float64)
    lo, hi = config.x_range_m
    grid = position_grid(config)
    chain = sensor_chain(config)
    values = np.empty((len(config.speeds_mps), chx.size, grid.size))
    for iv, v in enumerate(config.speeds_mps):
        dt = fine_step_s(config, v)
        x_load, resp = unit_response(track, v, chx, dt)
        out = chain(resp, dt)
        for j, xj in enumerate(chx):
            values[iv, j] = np.interp(grid, x_load - xj, out[j], left=0.0, right=0.0)
        # the table ends where the response has died out: taper the last 2% to 0 so
        # the truncation is continuous (it is ~1e-4 of the peak there)
        taper = np.minimum(1.0, np.minimum(grid - lo, hi - grid) / (0.02 * (hi - lo)))
        values[iv] *= taper
    return Basis(chx, lo, config.dx_m, np.array(config.speeds_mps), values, config.key())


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
