"""How the influence basis changes with the support stiffness of each sleeper near the section.

Why: a real site's sleepers do not sit on the nominal support. Each one's
ballast (or pad) stiffness Kt is off by several per cent (the benchmark: 5-10 %,
seed 4.2). A stiffer sleeper takes more of an axle's load and its neighbours
less: the shape each channel records changes, their sum (load conservation)
hardly does. Loads fitted to the nominal shapes then err by about 1 % per axle
and 0.5-1 % on the train mass, and no per-channel gain can say which.

``D_mj(x, v) = d f*_j(x, v) / d ln Kt_m`` is the first-order change of channel j's
influence function (seed eq. 9, after G(s) and the conditioning filter) with
the log-stiffness of sleeper m. With it the solver fits, per passage, the
relative stiffness delta_m of every sleeper from two bays before the first
channel to two bays after the last, together with the loads
(`wim_estimator.solver`, ``SolverOptions.site_fit``): the model of channel j
becomes ``f*_j + sum_m delta_m D_mj``.

Why one simulation is enough: the nominal track is uniform, so ``D_mj`` depends
only on the sleeper offset ``d = (x_j - x_m) / a`` (a: sleeper spacing) and the
load's position relative to channel j. Perturbing one sleeper in the middle of
the modelled rail by 1 % and recording the load cells of the sleepers 0, +-1,
..., +-``reach`` bays from it gives every table (tests check the invariance
to 1e-8 and the first-order accuracy against a fully re-simulated track).
Beyond 6 bays the change is below 1e-3 of the nearest channel's peak.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.special import chdtri

from wim_estimator.basis import (
    Basis,
    BasisConfig,
    cache_dir,
    cached,
    interp_in_speed,
    save_npz,
    tabulate,
)
from wim_model.track import TrackScales, build_track
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import HealthStatus

SENSITIVITY_VERSION = "1"
DEFAULT_REACH = 6  # bays: |d| <= 6, the change is < 1e-3 of the peak beyond
FD_STEP = 0.01  # relative step of the finite difference (first-order error ~1 %)


@dataclass(frozen=True, eq=False)
class SiteSensitivity:
    """Tables ``D_d(x, v)`` of the change of a channel's f* per unit of ln Kt of the
    sleeper ``d`` bays before it (same position and speed grid as the basis).

    Attributes
    ----------
    spacing_m : sleeper spacing a of the nominal track (m).
    reach : the tables cover offsets d = -reach ... reach (bays).
    x0_m, dx_m : position grid of the load relative to the channel (m).
    speed_mps : (n_v,) speed grid (m/s).
    values : (2 reach + 1, n_v, n_x) per unit of ln Kt (channel unit per N).
    sleeper_x_m : (n_sl,) every modelled sleeper's position, site frame (m).
    key : hash of the configuration (the basis key and the method).
    """

    spacing_m: float
    reach: int
    x0_m: float
    dx_m: float
    speed_mps: np.ndarray
    values: np.ndarray
    sleeper_x_m: np.ndarray
    key: str = ""

    def __post_init__(self) -> None:
        vals = np.asarray(self.values, dtype=np.float64)
        spd = np.atleast_1d(np.asarray(self.speed_mps, dtype=np.float64))
        if vals.ndim != 3 or vals.shape[:2] != (2 * self.reach + 1, spd.size):
            raise RecordError("sensitivity.values",
                              f"must be (2 reach + 1, n_speeds, n_x), got {vals.shape}")
        if not self.spacing_m > 0:
            raise RecordError("sensitivity.spacing_m", "must be > 0")
        object.__setattr__(self, "values", vals)
        object.__setattr__(self, "speed_mps", spd)
        object.__setattr__(self, "sleeper_x_m", np.asarray(self.sleeper_x_m, dtype=np.float64))

    def fits(self, basis: Basis) -> bool:
        """True when the tables share ``basis``'s position and speed grids."""
        return (np.isclose(self.x0_m, basis.x0_m) and np.isclose(self.dx_m, basis.dx_m)
                and self.values.shape[2] == basis.values.shape[2]
                and np.array_equal(self.speed_mps, basis.speed_mps))

    def sleepers_near(self, channel_x_m: np.ndarray, margin_bays: int) -> np.ndarray:
        """(n_m,) modelled sleepers from ``margin_bays`` before the first channel to as
        many after the last (m): the stiffnesses the solver fits."""
        chx = np.asarray(channel_x_m, dtype=np.float64)
        tol = 1e-6 + margin_bays * self.spacing_m
        x = self.sleeper_x_m
        return x[(x >= chx.min() - tol) & (x <= chx.max() + tol)]

    def pairs(self, channel_x_m: np.ndarray, sleeper_x_m: np.ndarray) -> np.ndarray:
        """(n_m, n_ch) index into ``values`` of D for (sleeper m, channel j), -1 beyond reach.

        Raises RecordError when a channel or sleeper is not on the sleeper grid.
        """
        chx = np.asarray(channel_x_m, dtype=np.float64)
        slx = np.asarray(sleeper_x_m, dtype=np.float64)
        d_real = (chx[None, :] - slx[:, None]) / self.spacing_m
        d = np.rint(d_real).astype(np.int64)
        if np.any(np.abs(d_real - d) > 1e-4):
            raise RecordError("sensitivity.channel_x_m",
                              f"channels must sit on the sleeper grid (spacing {self.spacing_m} m)")
        return np.where(np.abs(d) <= self.reach, d + self.reach, -1)

    def at_speed(self, speed_mps: float) -> np.ndarray:
        """(2 reach + 1, n_x) tables linearly interpolated in speed (clamped to the grid)."""
        return interp_in_speed(self.speed_mps, np.moveaxis(self.values, 1, 0), speed_mps)

    def corrected(self, basis: Basis, sleeper_x_m: np.ndarray, delta: np.ndarray,
                  speed_range_mps: tuple[float, float] | None = None) -> Basis:
        """``basis`` with every channel's f* moved by ``sum_m delta_m D_mj``.

        Parameters
        ----------
        sleeper_x_m : (n_m,) the sleepers of ``delta`` (m).
        delta : (n_m,) relative stiffness change of each (ln Kt, ~ fraction).
        speed_range_mps : keep only the grid speeds needed for this range (the
            solver's passages: a few slices instead of the whole table).
        """
        if not self.fits(basis):
            raise RecordError("sensitivity", "tables do not match the basis grid")
        pair = self.pairs(basis.channel_x_m, sleeper_x_m)
        dlt = np.asarray(delta, dtype=np.float64)
        coef = np.zeros((basis.n_channels, self.values.shape[0]))  # (n_ch, n_d)
        for m, j in zip(*np.nonzero(pair >= 0), strict=True):
            coef[j, pair[m, j]] += dlt[m]
        lo, hi = 0, basis.speed_mps.size
        if speed_range_mps is not None:
            spd = basis.speed_mps
            lo = max(0, int(np.searchsorted(spd, speed_range_mps[0], side="right")) - 1)
            hi = min(spd.size, int(np.searchsorted(spd, speed_range_mps[1])) + 1)
        values = basis.values[lo:hi] + np.einsum("jd,dvx->vjx", coef, self.values[:, lo:hi])
        return Basis(basis.channel_x_m, basis.x0_m, basis.dx_m, basis.speed_mps[lo:hi],
                     values, basis.key)


def sensitivity_key(config: BasisConfig, reach: int = DEFAULT_REACH) -> str:
    doc = {"basis": config.key(), "version": SENSITIVITY_VERSION, "reach": reach,
           "step": FD_STEP, "parameter": "kt"}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:20]


def compute_sensitivity(config: BasisConfig, reach: int = DEFAULT_REACH) -> SiteSensitivity:
    """Tabulate ``D_d`` by a finite difference of one sleeper's Kt on the nominal track.

    Kt is the support stiffness under the sleeper (the ballast in a two-layer
    support); the load cell of a perturbed sleeper sees both its own change and
    the redistribution, exactly as on a real site.
    """
    params = config.track
    nominal = build_track(params)
    xs = nominal.sleeper_x_m
    steps = np.diff(xs)
    if steps.size == 0 or np.ptp(steps) > 1e-9:
        raise RecordError("sensitivity.track", "needs a uniform sleeper spacing")
    c = xs.size // 2
    if c - reach < 0 or c + reach >= xs.size:
        raise RecordError("sensitivity.reach", f"{reach} bays exceed the modelled rail")
    probes = xs[c - reach : c + reach + 1]  # channel d bays after the perturbed sleeper
    kt = np.ones(params.n_sleepers)
    kt[c] = 1.0 + FD_STEP
    stiff = build_track(params, scales=TrackScales(kt=kt))
    diff = (tabulate(stiff, probes, config, "sensitivity 1/2")
            - tabulate(nominal, probes, config, "sensitivity 2/2"))
    values = np.transpose(diff / np.log1p(FD_STEP), (1, 0, 2))
    return SiteSensitivity(float(steps[0]), reach, config.x_range_m[0], config.dx_m,
                           np.array(config.speeds_mps), values, xs, sensitivity_key(config, reach))


def save_sensitivity(sens: SiteSensitivity, path: Path) -> None:
    save_npz(path, grid=np.array([sens.spacing_m, sens.reach, sens.x0_m, sens.dx_m]),
             speed_mps=sens.speed_mps, values=sens.values, sleeper_x_m=sens.sleeper_x_m,
             key=np.array(sens.key))


def load_sensitivity(path: Path) -> SiteSensitivity:
    try:
        with np.load(path) as z:
            a, reach, x0, dx = (float(v) for v in z["grid"])
            return SiteSensitivity(a, int(reach), x0, dx, z["speed_mps"], z["values"],
                                   z["sleeper_x_m"], str(z["key"]))
    except (OSError, KeyError, ValueError) as exc:
        raise RecordError(str(path), f"not a readable sensitivity file ({exc})") from exc


def get_sensitivity(config: BasisConfig, *, cache: Path | None = None) -> SiteSensitivity:
    """The sensitivity tables for ``config``: disk cache, else computed (~2 basis times)."""
    key = sensitivity_key(config)
    path = (cache or cache_dir()) / f"sensitivity-{key}.npz"
    return cached(path, key, lambda: compute_sensitivity(config), load_sensitivity,
                  save_sensitivity)


@dataclass(frozen=True, eq=False)
class SiteStiffness:
    """What the passages so far say of a site's sleeper stiffnesses: the posterior of
    the site fit, carried to the next passage as its prior.

    Attributes
    ----------
    basis_key : key of the (nominal) basis it belongs to; another layout ignores it.
    sleeper_x_m : (n_m,) the sleepers (m).
    delta : (n_m,) relative stiffness change of each (ln Kt vs nominal).
    cov : (n_m, n_m) its covariance.
    passages : how many passages it has learnt from.
    """

    basis_key: str
    sleeper_x_m: np.ndarray
    delta: np.ndarray
    cov: np.ndarray
    passages: int = 0

    def __post_init__(self) -> None:
        x = np.asarray(self.sleeper_x_m, dtype=np.float64).reshape(-1)
        d = np.asarray(self.delta, dtype=np.float64).reshape(-1)
        c = np.asarray(self.cov, dtype=np.float64)
        if d.shape != x.shape or c.shape != (x.size, x.size):
            raise RecordError("site_stiffness", f"needs delta ({x.size},) and cov "
                              f"({x.size}, {x.size}), got {d.shape} and {c.shape}")
        if not (np.all(np.isfinite(d)) and np.all(np.isfinite(c))
                and np.all(np.diag(c) > 0)):
            raise RecordError("site_stiffness.cov", "must be finite with a positive diagonal")
        object.__setattr__(self, "sleeper_x_m", x)
        object.__setattr__(self, "delta", d)
        object.__setattr__(self, "cov", c)

    def matches(self, basis_key: str, sleeper_x_m: np.ndarray) -> bool:
        x = np.asarray(sleeper_x_m, dtype=np.float64)
        return (self.basis_key == basis_key and x.shape == self.sleeper_x_m.shape
                and bool(np.allclose(x, self.sleeper_x_m, atol=1e-6)))

    def conflict(self, posterior: SiteStiffness) -> float:
        """Innovation chi^2 of a passage fitted with this prior: how far the passage's own
        data (its information on the stiffnesses, posterior minus prior) put them from
        this prior, in units of both their uncertainties.

        For the linear Gaussian fit, with prior (mu, P) and posterior (d, S), the data
        alone say d_D with covariance D = (S^-1 - P^-1)^-1; then u = P^-1 (d - mu) =
        D^-1 (d_D - d) and (d_D - mu)^T (P + D)^-1 (d_D - mu) = (d - mu)^T u + u^T D u,
        chi^2 with n_m degrees of freedom when the site is the one the prior knows
        (directions the data do not see add nothing: u is zero there).
        """
        inv_p = np.linalg.inv(self.cov)
        info = np.linalg.inv(posterior.cov) - inv_p
        u = inv_p @ (posterior.delta - self.delta)
        return float((posterior.delta - self.delta) @ u
                     + u @ np.linalg.pinv(info, rcond=1e-9, hermitian=True) @ u)

    def to_dict(self) -> dict[str, object]:
        return {"basis_key": self.basis_key, "sleeper_x_m": self.sleeper_x_m.tolist(),
                "delta": self.delta.tolist(), "cov": self.cov.tolist(),
                "passages": self.passages}

    @classmethod
    def from_dict(cls, doc: dict, path: str = "site_stiffness") -> SiteStiffness:
        try:
            return cls(str(doc["basis_key"]), doc["sleeper_x_m"], doc["delta"], doc["cov"],
                       int(doc["passages"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise RecordError(path, f"not a site stiffness record ({exc})") from exc


class SiteLearning:
    """The site's sleeper stiffnesses learnt from traffic, one `SiteStiffness` per rail.

    Each passage's site fit starts from what the earlier ones found (its prior)
    and hands its posterior on, so the stiffnesses sharpen with every train
    without any reference load; ``drift`` (relative stiffness per passage, a
    random walk) keeps the estimate able to follow a site that changes (ballast
    settling, a sleeper working loose) and bounds its confidence.
    ``save``/``load`` keep it across restarts (JSON, written atomically).
    """

    CHANGE_P = 1e-3  # false "site changed" rate per passage on an unchanged site, ideally
    DISPERSION_MIN = 4.0  # the innovation chi^2 of bouncing trains' fits: `site_changed`

    def __init__(self, drift: float = 0.002) -> None:
        if not (math.isfinite(drift) and drift >= 0):
            raise RecordError("site_learning.drift", f"must be finite and >= 0, got {drift}")
        self.drift = drift
        self.rails: dict[str, SiteStiffness] = {}

    def prior(self, rail: str) -> SiteStiffness | None:
        """The prior of the next passage on ``rail`` (the posterior plus one step of drift)."""
        s = self.rails.get(rail)
        if s is None:
            return None
        return SiteStiffness(s.basis_key, s.sleeper_x_m, s.delta,
                             s.cov + self.drift ** 2 * np.eye(s.delta.size), s.passages)

    def update(self, rail: str, posterior: SiteStiffness) -> None:
        self.rails[rail] = posterior

    def forget(self, rail: str) -> None:
        """Start ``rail`` afresh (its site changed: `site_changed`)."""
        self.rails.pop(rail, None)

    def site_changed(self, prior: SiteStiffness, posterior: SiteStiffness,
                     quality: float = 1.0) -> bool:
        """True when a passage fitted with ``prior`` contradicts it: its innovation chi^2
        (`SiteStiffness.conflict`) beyond the chi^2 quantile 1 - ``CHANGE_P`` of its n_m
        degrees of freedom times the passage's dispersion, max(``quality``,
        ``DISPERSION_MIN``), ``quality`` being that of the passage's own fit (without the
        prior, which, wrong, raises the quality of the fit it constrains): the sleepers
        were re-tamped, replaced, or a support failed, and the prior, confident and wrong,
        would bias the loads.

        Why a dispersion: the posteriors take the residual for white noise at the quiet
        samples' level and the loads for constant. A real train bounces: where the
        residual under the axles is ``quality`` (`Solution.quality`) times that noise
        (realistic load cells), the stiffnesses are known about that many times less well
        than they say; where the noise hides it (the seed's cells, quality 1.0-1.1) the
        bounce still moves them by more than their posterior. Measured (model e, the field
        benchmark's sites 1000-1001 and 2000-2002 on FRA class 6 and 5 rails, 14 sleepers,
        quantile 36.1; the site learnt from trains at 5, 7.5, 10 m/s, then one at 8 m/s):
        one site's trains give 5.6-81 with the seed's cells (126 on site 1002, class 5)
        and 2.9-29 times the quality with realistic ones (quality 4-96, 30 trains); the
        site with one sleeper's support 30 % softer 4059-5361 (seed's) and 638-3842 times
        the quality (realistic), 50 % softer 11348-15159 and 1245-7090 times, another
        site 1266-15724 and 842-8396 times. None of these is judged wrongly against
        max(quality, 4). On smooth rails (model a, the seed's noise, quality 1) this
        raises the limit from 36 to 144: traffic that changes the site with every train
        gave 73-2169 there, one site's trains 4-26."""
        limit = float(chdtri(prior.delta.size, self.CHANGE_P))
        dispersion = quality if math.isfinite(quality) else 1.0
        return prior.conflict(posterior) > limit * max(dispersion, self.DISPERSION_MIN)

    def to_dict(self) -> dict[str, object]:
        return {"drift": self.drift, "rails": {r: s.to_dict() for r, s in self.rails.items()}}

    @classmethod
    def from_dict(cls, doc: dict, path: str = "site_learning") -> SiteLearning:
        try:
            out = cls(float(doc["drift"]))
            for rail, s in doc["rails"].items():
                out.rails[rail] = SiteStiffness.from_dict(s, f"{path}: rails.{rail}")
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise RecordError(path, f"not a site-learning file ({exc})") from exc
        return out

    def save(self, path: str | Path) -> None:
        write_json_atomic(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> SiteLearning:
        return cls.from_dict(read_json(path, "a site-learning file"), str(path))


def write_json_atomic(path: str | Path, doc: object) -> None:
    """Write ``doc`` as JSON to ``path`` through a temporary file: a crash mid-write
    leaves the previous file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc))
    os.replace(tmp, path)


def read_json(path: str | Path, what: str) -> dict:
    """The JSON object in ``path``; `RecordError` naming the file when it is not ``what``."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError, RecursionError) as exc:  # (a document nested too deep)
        raise RecordError(str(path), f"not {what} ({type(exc).__name__}: {exc})") from exc
    if not isinstance(doc, dict):
        raise RecordError(str(path), f"not {what} (a JSON {type(doc).__name__})")
    return doc


def stiffness_status(name: str, stiffness: SiteStiffness, warn_change: float = 0.25
                     ) -> HealthStatus:
    """The learnt stiffnesses of one rail as a ``/diagnostics`` status (track health).

    One value per sleeper, key ``kt_pct@x=<x>m``, value ``<change> ± <std>`` in %
    of the nominal support stiffness. WARN when a sleeper is off by more than
    ``warn_change`` (relative) and by more than 3 standard errors: a support far
    from nominal (a void under the sleeper, a failing pad) and beyond the first
    order the fit assumes.
    """
    std = np.sqrt(np.diag(stiffness.cov))
    change = np.expm1(stiffness.delta)  # ln Kt -> relative change
    values = [("passages", str(stiffness.passages))]
    values += [(f"kt_pct@x={x:+.2f}m", f"{100 * c:+.1f} ± {100 * s:.1f}")
               for x, c, s in zip(stiffness.sleeper_x_m, change, std, strict=True)]
    off = np.nonzero((np.abs(change) > warn_change) & (np.abs(stiffness.delta) > 3 * std))[0]
    if off.size:
        worst = off[np.argmax(np.abs(change[off]))]
        message = (f"sleeper at x = {stiffness.sleeper_x_m[worst]:+.2f} m: support "
                   f"{100 * change[worst]:+.0f} % against nominal")
        return HealthStatus(name, "warn", message, values=tuple(values))
    return HealthStatus(name, "ok", f"sleeper stiffnesses from {stiffness.passages} passage(s)",
                        values=tuple(values))
