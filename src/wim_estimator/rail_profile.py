"""Static loads with the site's rail profile as the train's one shared unknown.

Every vehicle of a train runs over the same rail, and its wheel forces are those of a
linear system driven by that rail's vertical profile (`wim_model.rough_rail`: the
vehicle's suspension on its contact springs, which reproduces the coupled simulation's
contact forces at a correlation of 0.999: tests/test_rough_rail.py). So instead of
giving each vehicle its own free modal amplitudes (`dynamic.static_loads`), the profile
itself can be the unknown: over the
stretch behind and under the zone (a period of `ProfileModel.period_m`) it is a sum of
harmonics r(x) = sum_k a_k cos Omega_k (x - x_e) + b_k sin Omega_k (x - x_e), and every
axle's dynamic force is linear in (a, b) through its vehicle's transfer function at
omega = Omega v. The profile's spectrum is its prior: the rail class's PSD S(Omega)
gives a_k, b_k independent of variance S(Omega_k) dOmega (a stationary Gaussian
profile on the period), times the site's roughness squared relative to the reference
rail. One passage's fit (`profile_loads`) then has the static loads (flat prior), the
profile's harmonics and an offset and a zero drift per channel as unknowns, and its
posterior holds what every axle's force over the zone tells of the rail and so of every
other vehicle's bounce: the information one vehicle's modes alone do not have (their
amplitudes are tied across vehicles, and to the forced response at the profile's
wavelengths).

The data are weighed in two passes, as `static_loads` does: white at the channels'
noise, then, over the first fit's residual, by its correlation time (`dynamic.
correlation_samples`) and its chi^2 per degree of freedom beyond 1 (what the model does
not describe counts as noise of that size). Samples are averaged in blocks of
`ProfileModel.decimate` (the signals are band-limited by the load cells' G(s), 20 Hz;
blocks of 10 ms keep 94 % of a 20 Hz component and cost 10x less).

On the field benchmark (`wim-bench field`, docs/estimator.md) `best` takes it per vehicle
where the dynamic table says it is the most accurate, given what the site's other trains
told of the rail (`RailEvidence`): the wagon-mass p95 at 15-40 m/s is 0.10-0.51 of the
constant loads' (0.34-0.83 with the modal fit alone; session 13's campaign).

A vehicle's response depends on its mass, which is being estimated: the fit is
nonlinear in it, with more than one fixed point, and `profile_loads` descends its
penalised misfit over the masses the vehicles are modelled at, from three starts.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal, get_args

import numpy as np

from wim_estimator.basis import Basis, RigidAxles, Windows
from wim_estimator.dynamic import (
    REFERENCE_PSD,
    StaticSolution,
    correlation_samples,
    scaled_vehicle,
)
from wim_estimator.learnt_site import SITE_LEARN_MAX_SPEED_MPS
from wim_estimator.sensitivity import SiteSensitivity
from wim_estimator.solver import Solution, SolverOptions, kinematic_columns, site_columns
from wim_model.irregularity import psd_function
from wim_model.rough_rail import wheel_force_transfer
from wim_model.vehicles import Vehicle
from wim_msgs_py.errors import RecordError

# the paper track's static point stiffness over a sleeper (wim_model.rough_rail.
# point_stiffness_n_per_m(track_preset("paper")): 1.23e8 N/m; the Winkler value is 1.225e8)
PAPER_TRACK_K_N_PER_M = 1.23e8


# Where the mass passes start (`profile_loads`): every vehicle scaled to its constant
# loads' mass, or to its constant loads axle by axle, or its type as catalogued.
MassStart = Literal["constant", "constant_by_axle", "nominal"]


@dataclass(frozen=True)
class ProfileModel:
    """The rail profile's representation and prior.

    period_m : the stretch the harmonics describe, ending ``lead_m`` past the zone's last
        channel (m): longer than a vehicle's memory of the rail behind it (its slowest
        free decay, 1.74 s in the catalogue, times the speed) plus a train's length.
    band_m : (shortest, longest) wavelength of the harmonics (m).
    psd : the spectrum's shape (`wim_model.irregularity.PSDS`), ``roughness`` its
        amplitude (1: the spectrum as named; FRA class 6 is 0.40 of class 5's).
    track_k_n_per_m : the track's static point stiffness, in series with the contact.
    decimate : samples averaged per row of the fit.
    mass_passes : fits at most from each start, the first with each vehicle scaled to
        the start's loads, each later one to a step towards the last accepted fit's
        loads (`profile_loads`).
    mass_starts : the descents' starts (`MassStart`), the fit of least misfit kept.
    """

    period_m: float = 256.0
    band_m: tuple[float, float] = (2.0, 100.0)
    psd: str = REFERENCE_PSD
    roughness: float = 0.4
    track_k_n_per_m: float = PAPER_TRACK_K_N_PER_M
    lead_m: float = 10.0
    decimate: int = 10
    mass_passes: int = 6
    mass_starts: tuple[MassStart, ...] = ("constant", "constant_by_axle", "nominal")

    def validate(self, path: str = "profile") -> None:
        """Raise `RecordError` naming the first bad field."""
        lo, hi = self.band_m
        checks = {
            "period_m": math.isfinite(self.period_m) and self.period_m >= hi,
            "band_m": math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi,
            "roughness": math.isfinite(self.roughness) and self.roughness > 0,
            "track_k_n_per_m": math.isfinite(self.track_k_n_per_m) and self.track_k_n_per_m > 0,
            "lead_m": math.isfinite(self.lead_m) and self.lead_m >= 0,
            "decimate": self.decimate >= 1,
            "mass_passes": self.mass_passes >= 1,
            "mass_starts": len(self.mass_starts) >= 1
            and all(m in get_args(MassStart) for m in self.mass_starts),
        }
        for name, ok in checks.items():
            if not ok:
                raise RecordError(f"{path}.{name}", f"out of range: {getattr(self, name)!r}")
        psd_function(self.psd)

    def harmonics(self) -> np.ndarray:
        """(n_k,) the harmonics' spatial frequencies Omega_k = 2 pi k / period (rad/m)
        inside the band."""
        k = np.arange(1, int(self.period_m / self.band_m[0]) + 1)
        om = 2.0 * math.pi * k / self.period_m
        return om[(om >= 2.0 * math.pi / self.band_m[1]) & (om <= 2.0 * math.pi / self.band_m[0])]

    def prior_var(self) -> np.ndarray:
        """(2 n_k,) the prior variances of (a, b) (m^2): S(Omega_k) dOmega roughness^2."""
        om = self.harmonics()
        v = psd_function(self.psd)(om) * (2.0 * math.pi / self.period_m) * self.roughness**2
        return np.r_[v, v]


@dataclass(frozen=True, eq=False)
class RailEvidence:
    """What passages told of a site's rail profile: the likelihood of the harmonics
    (a, b) of `ProfileModel.harmonics`, their static loads, offsets and drifts
    integrated out, in information form: ``precision`` (2 n_k, 2 n_k) (1/m^2) and
    ``shift`` (2 n_k,) (1/m), the harmonics' maximum-likelihood estimate solving
    precision x = shift. The rail is the same for every train over the site, and in a
    linear Gaussian model independent passages' evidence adds: a fit given the site's
    evidence (`profile_loads` ``rail``) has the posterior of the spectrum's prior times
    every passage's likelihood. ``passages``: how many were added.

    Example
    -------
    >>> import numpy as np
    >>> e = RailEvidence(np.eye(2), np.ones(2), 1)
    >>> (e + e - e).passages, float((e + e).shift[0])
    (1, 2.0)
    >>> four = e + e + e + e
    >>> four.worth(2.0).passages, float(four.worth(2.0).shift[0]), four.worth(8.0) is four
    (2.0, 2.0, True)
    """

    precision: np.ndarray
    shift: np.ndarray
    passages: float

    def worth(self, passages: float) -> RailEvidence:
        """This evidence counted as at most ``passages`` passages (scaled by passages /
        self.passages when it holds more): what the model misses at one site is much
        the same for every train over it, so it does not average out over them."""
        if self.passages <= passages:
            return self
        f = passages / self.passages
        return RailEvidence(f * self.precision, f * self.shift, passages)

    def __add__(self, other: RailEvidence) -> RailEvidence:
        return RailEvidence(self.precision + other.precision, self.shift + other.shift,
                            self.passages + other.passages)

    def to_dict(self) -> dict[str, object]:
        return {"precision": self.precision.tolist(), "shift": self.shift.tolist(),
                "passages": self.passages}

    @classmethod
    def from_dict(cls, doc: dict, path: str = "rail") -> RailEvidence:
        """Read `to_dict`'s record; `RecordError` naming the field that is not a finite
        symmetric (2 n_k, 2 n_k) precision, a (2 n_k,) shift or a positive count."""
        try:
            precision = np.asarray(doc["precision"], dtype=float)
            shift = np.asarray(doc["shift"], dtype=float)
            passages = float(doc["passages"])
        except (KeyError, TypeError, ValueError) as exc:
            raise RecordError(path, f"not a rail's evidence ({exc})") from exc
        n = shift.size
        if shift.shape != (n,) or not np.all(np.isfinite(shift)):
            raise RecordError(f"{path}.shift", f"must be finite, of one axis ({shift.shape})")
        if precision.shape != (n, n) or not np.all(np.isfinite(precision)) \
                or not np.allclose(precision, precision.T, rtol=1e-9, atol=0.0):
            raise RecordError(f"{path}.precision", f"must be a finite symmetric {n} x {n} "
                              f"matrix, got {precision.shape}")
        if not (math.isfinite(passages) and passages > 0):
            raise RecordError(f"{path}.passages", f"must be finite and > 0, got {passages}")
        return cls(precision, shift, passages)

    def __sub__(self, other: RailEvidence) -> RailEvidence:
        return RailEvidence(self.precision - other.precision, self.shift - other.shift,
                            self.passages - other.passages)


@dataclass(frozen=True, eq=False)
class ExtraUnknowns:
    """Parameters the solver fitted on constant loads, taken up again as unknowns of a
    profile fit (the site's sleeper stiffnesses, ln Kt: `wim_estimator.solver.
    site_columns`; the kinematics' shift, m, and speed scale: `kinematic_columns`):
    ``columns`` (n_m, n_ch, n_s) the change of the solution's model per unit of each,
    ``at`` (n_m,) the values the solution's residual was taken at, ``prior_sd`` (n_m,)
    the standard deviation of each about 0 (the nominal track; the counter's motion)."""

    columns: np.ndarray
    at: np.ndarray
    prior_sd: np.ndarray

    def __add__(self, other: ExtraUnknowns) -> ExtraUnknowns:
        return ExtraUnknowns(np.concatenate([self.columns, other.columns]),
                             np.r_[self.at, other.at], np.r_[self.prior_sd, other.prior_sd])


@dataclass(frozen=True, eq=False)
class ProfileSolution:
    """`profile_loads`' result: ``loads_n`` (n_axles,) the static loads (N per wheel),
    ``cov`` (n_axles, n_axles) their posterior covariance (N^2: the noise's and the
    profile's share, the data weighed as the second pass did), ``profile`` (2 n_k,) the
    harmonics' posterior mean (m), ``data_scale`` the second pass's factor on the noise
    variance (correlation time x chi^2 per dof, >= 1 per block of samples), ``objective``
    the first pass's penalised misfit (the white-weighted residual's sum of squares plus
    the harmonics' prior and ``rail`` terms: minus twice the log posterior at its mode, up
    to a constant; what the mass passes descend), ``fitted``
    (n_vehicles,) the vehicles whose forces the profile drives (a type the catalogue does
    not know, or whose axles are not its type's, keeps constant forces in the fit),
    ``evidence`` what this passage alone tells of the rail (`RailEvidence`, the data
    weighed as the second pass did), ``extra`` (n_m,) the values of the fit's
    `ExtraUnknowns` (in their order: stiffnesses, then shift m and speed scale - 1;
    empty without)."""

    loads_n: np.ndarray
    cov: np.ndarray
    profile: np.ndarray
    data_scale: float
    objective: float
    fitted: np.ndarray
    evidence: RailEvidence
    extra: np.ndarray
    _design: _System | None = field(default=None, repr=False)
    _inputs: tuple = field(default=(), repr=False)  # (model, vehicles, vehicle of axle)

    def given(self, rail: RailEvidence | None) -> ProfileSolution:
        """The same passage fitted again given what other passages told of the site's
        ``rail`` (`RailEvidence`), on this fit's design (its data's block means and
        harmonics, not built again), in one pass with each vehicle scaled to this
        fit's loads axle by axle, as `profile_loads`' later passes."""
        if self._design is None:
            raise RecordError("profile_solution", "was not made by profile_loads")
        model, vehicles, vehicle_of = self._inputs
        return self._design.fit(model, vehicles, vehicle_of, self.loads_n, rail,
                                by_axle=True)


def _block_mean(a: np.ndarray, k0: int, dec: int, n_rows: int) -> tuple[int, np.ndarray]:
    """The block means over rows of ``dec`` samples of ``a`` (..., n_t) starting at sample
    ``k0``: (first row, (..., n_rows_covered)), each the sum of the block's samples in
    ``a`` over ``dec`` (zeros outside)."""
    r0 = k0 // dec
    n_t = a.shape[-1]
    n_b = min(-(-(k0 + n_t) // dec) - r0, n_rows - r0)
    if n_t == 0 or n_b <= 0:
        return r0, np.zeros((*a.shape[:-1], 0), dtype=np.result_type(a, float))
    starts = np.maximum((r0 + np.arange(n_b)) * dec - k0, 0)
    m = min(n_t, (r0 + n_b) * dec - k0)  # (samples past the last row are not counted)
    return r0, np.add.reduceat(a[..., :m], starts, axis=-1) / dec


def _phase_means(om: np.ndarray, dx_m: np.ndarray, values: np.ndarray, k0: int, dec: int,
                 lo: int, hi: int) -> np.ndarray:
    """(n_k, n_ch, hi - lo) complex: the block means (rows of ``dec`` samples, row r from
    sample r dec) over rows lo..hi of ``values`` (n_ch, n_t; its first sample is sample
    ``k0``, zeros outside) times e^{i om_k dx} (``om`` (n_k,) rad/m, consecutive multiples
    of one wavenumber, as `ProfileModel.harmonics`; ``dx_m`` (n_t,) m). Each row is a
    product of the (n_k, dec) phases and the (dec, n_ch) values, and the phases are
    powers of the step's, e^{i om_k dx} = e^{i om_0 dx} (e^{i (om_1 - om_0) dx})^k: one
    exponential a sample, not one per harmonic (rounding 1e-14 after 126 harmonics)."""
    n_b = hi - lo
    s0 = max(lo * dec - k0, 0)
    s1 = min(max(hi * dec - k0, s0), values.shape[-1])
    pre = k0 + s0 - lo * dec  # zeros before the axle's first sample in row lo
    dx = dx_m[s0:s1]
    step = om[1] - om[0] if om.size > 1 else 0.0
    e = np.empty((om.size, s1 - s0), dtype=complex)
    e[0] = np.exp(1j * om[0] * dx)
    e[1:] = np.exp(1j * step * dx)
    np.cumprod(e, axis=0, out=e)
    phase = np.zeros((om.size, n_b * dec), dtype=complex)
    phase[:, pre:pre + e.shape[1]] = e
    vals = np.zeros((values.shape[0], n_b * dec))
    vals[:, pre:pre + e.shape[1]] = values[:, s0:s1]
    phase = phase.reshape(om.size, n_b, dec).transpose(1, 0, 2)  # (n_b, n_k, dec)
    vals = vals.reshape(-1, n_b, dec).transpose(1, 2, 0)  # (n_b, dec, n_ch)
    out = np.matmul(phase.real, vals) + 1j * np.matmul(phase.imag, vals)
    return out.transpose(1, 2, 0) / dec


def _axle_functions(model: ProfileModel, train_vehicles: Sequence[Vehicle | None],
                    vehicle_of: np.ndarray, loads_n: np.ndarray, offsets_m: np.ndarray,
                    speed_mps: np.ndarray, by_axle: bool) -> list[np.ndarray | None]:
    """Per axle, (n_k,) complex z_ik = sum_j T_ij e^{i Omega (o_i - o_j)} over its
    vehicle's wheels j (None: a vehicle the catalogue does not know), each vehicle scaled
    to ``loads_n`` (`scaled_vehicle`, axle by axle with ``by_axle``)."""
    om = model.harmonics()
    out: list[np.ndarray | None] = [None] * vehicle_of.size
    for k, veh in enumerate(train_vehicles):
        axles = np.nonzero(vehicle_of == k)[0]
        if veh is None or axles.size != veh.n_axles:
            continue
        v = float(np.mean(speed_mps[axles]))
        t = wheel_force_transfer(scaled_vehicle(veh, loads_n[axles], by_axle), om * v,
                                 model.track_k_n_per_m)
        o = offsets_m[axles]
        for a, i in enumerate(axles):
            out[i] = np.einsum("kj,kj->k", t[:, a, :],
                               np.exp(1j * om[:, None] * (o[a] - o[None, :])))
    return out


def profile_loads(ax: RigidAxles, speeds_mps: np.ndarray, basis: Basis, sol: Solution,
                  train_vehicles: Sequence[Vehicle | None], vehicle_of: np.ndarray,
                  model: ProfileModel | None = None, rail: RailEvidence | None = None,
                  extra: ExtraUnknowns | None = None) -> ProfileSolution:
    """Static wheel loads of one passage with the rail profile as the shared unknown.

    Parameters
    ----------
    ax, speeds_mps : the rigid train's axle positions and speeds (m/s, (n_axles,)) given
        to `solve`.
    basis : the basis ``sol`` was fitted on (the site's, learnt or not).
    sol : its `best` solution, with its residual (n_ch, n_s) kept.
    train_vehicles : the vehicles by RFID type (None: unknown, its loads stay constant).
    vehicle_of : (n_axles,) vehicle index of every axle.
    model : the profile's representation and prior (`ProfileModel`).
    rail : what other passages over the site told of its rail (`RailEvidence`, of the
        same ``model``'s harmonics), added to the spectrum's prior; None: the prior alone.
    extra : parameters ``sol`` fitted on constant loads, fitted again with the profile
        (`ExtraUnknowns`, `add_profile`); None: kept as ``sol`` fitted them.

    A vehicle's response depends on its mass (a loaded wagon's body bounce is near 2 Hz
    at 6 % damping: 3 % more mass moves it 1.5 %, which changes the response near
    resonance by a fifth), known only through the loads being estimated. From each of
    ``model.mass_starts`` (the vehicles scaled to the constant loads' mass, or to the
    constant loads axle by axle, or as catalogued) the fit is refitted up to
    ``model.mass_passes`` - 1 times, each scaled axle by axle (how a load is shared
    between the axles moves the body's centre and the bogies' pivots: `scaled_vehicle`)
    a step (`MASS_STEPS`) from the last accepted loads towards its fit's, the first step
    that lowers the fit's penalised misfit (`ProfileSolution.objective`) accepted: a
    descent, not a bare fixed-point iteration, which can run to a fixed point far from
    the truth; it ends when no step lowers the misfit or the loads move by less than
    `MASS_TOLERANCE`. The descents' fit of the least misfit is returned: the fit is
    nonlinear in the masses and a descent finds a local minimum, which from one start
    can be a wrong one.
    """
    model = model or ProfileModel()
    model.validate()
    if sol.residual.size == 0:
        raise RecordError("solution.residual", "profile_loads needs the fit's residual")
    n_c = 2 * model.harmonics().size
    if rail is not None and (rail.precision.shape != (n_c, n_c) or rail.shift.shape != (n_c,)):
        raise RecordError("rail", f"evidence of {rail.shift.shape} harmonics, the model has "
                          f"{n_c}")
    system = _System.build(ax, speeds_mps, basis, sol, model, extra)
    starts = {"constant": (sol.loads_n, False), "constant_by_axle": (sol.loads_n, True),
              "nominal": (_nominal_loads_n(train_vehicles, vehicle_of, sol.loads_n), True)}
    fits = [_descend(system, model, train_vehicles, vehicle_of, rail, *starts[s])
            for s in model.mass_starts]
    return min(fits, key=lambda f: f.objective)


def _nominal_loads_n(train_vehicles: Sequence[Vehicle | None], vehicle_of: np.ndarray,
                     loads_n: np.ndarray) -> np.ndarray:
    """(n_axles,) each known vehicle's catalogue wheel loads on one rail (its type as
    catalogued), ``loads_n`` for the others (N)."""
    out = np.array(loads_n, dtype=float)
    for k, veh in enumerate(train_vehicles):
        m = vehicle_of == k
        if veh is not None and veh.n_axles == int(m.sum()):
            out[m] = 0.5 * np.asarray(veh.axle_loads_n, dtype=float)
    return out


def _descend(system: _System, model: ProfileModel, train_vehicles: Sequence[Vehicle | None],
             vehicle_of: np.ndarray, rail: RailEvidence | None, at: np.ndarray,
             by_axle: bool) -> ProfileSolution:
    """The mass passes from the vehicles scaled to ``at`` (axle by axle with ``by_axle``):
    at most ``model.mass_passes`` fits, each later one a step (`MASS_STEPS`) from the
    last accepted loads towards its fit's, the first that lowers the penalised misfit."""
    fit = system.fit(model, train_vehicles, vehicle_of, at, rail, by_axle=by_axle)
    fits = 1
    while fits < model.mass_passes:
        for step in MASS_STEPS[:model.mass_passes - fits]:
            to = at + step * (fit.loads_n - at)
            trial = system.fit(model, train_vehicles, vehicle_of, to, rail, by_axle=True)
            fits += 1
            if trial.objective < fit.objective:
                break
        else:
            break  # no step tried lowers the misfit: a minimum along the iteration
        moved = float(np.max(np.abs(to - at) / np.maximum(np.abs(at), 1.0)))
        at, fit = to, trial
        if moved < MASS_TOLERANCE:
            break
    return fit


# The mass passes' steps from the model's loads towards the last fit's, tried in turn
# until one lowers the fit's penalised misfit (`ProfileSolution.objective`). The fit's
# loads are a fixed point of the iteration, and it has more than one: on the field bench
# (class 5, 30 m/s, site 1005's part-loaded Sgns, realistic cells) the full step from
# the constant loads went to one 20 % light, of a misfit 1.22 x the one near the truth
# that the halved step reached (wagon -2.8 %).
MASS_STEPS = (1.0, 0.5, 0.25)
MASS_TOLERANCE = 5e-4  # converged: no axle's model load moved by more (relative)


# rows of the design built at a time (its memory: the unknowns its rows see, `_chunks`,
# x n_ch x this)
CHUNK_ROWS = 1000
# The harmonics' block means of every axle, kept between the fit's passes over the
# design when they fit in this (bytes): 2.2 MB an axle at 20 m/s, 126 harmonics, 10
# channels (a 5-vehicle train 40 MB; 100 wagons 0.9 GB, and 1/v longer when slower).
# Beyond it they are made again for each chunk from the axle's samples (`_phase_means`):
# the same numbers (the same sums over the same samples), memory bounded by the chunk,
# the profile fit 2.3 x the CPU (a Bo'Bo' and 100 wagons, 404 axles, 20 m/s: 41 CPU-s,
# the process's peak 844 MB, against 17.8 CPU-s and 1.45 GB kept).
PHASE_CACHE_BYTES = 256e6


@dataclass(frozen=True, eq=False)
class _System:
    """What the profile fit's design shares between passes: the residual's block means,
    each row's weight, the offset's and the drift's columns, and per axle its first row,
    the block means of its influence (n_ch, n_b) and of its influence times each
    harmonic's e^{i Omega (x - x_e)} ((n_k, n_ch, n_b) complex, `phase_rows`: a vehicle's
    response is a complex factor per harmonic, so the mass passes only rescale these;
    kept when they fit in `PHASE_CACHE_BYTES`, else made per chunk from the axle's
    samples), and the block means of the columns of what the solver fitted that the fit
    takes up again (`ExtraUnknowns`: stiffnesses, kinematics; none otherwise). A row is
    the mean of ``decimate`` samples (the last one of fewer, weighed by how many)."""

    sol: Solution
    offsets_m: np.ndarray
    speeds_mps: np.ndarray
    rows: np.ndarray  # (n_ch, n_rows) block means of the residual
    w: np.ndarray  # (n_ch, n_rows) weight of each row: 1 / its noise variance
    ones: np.ndarray  # (n_rows,) the offset's column: the share of the block with samples
    drift: np.ndarray  # (n_rows,) the zero drift's column (time over the passage, -1/2..1/2)
    first: np.ndarray  # (n_axles,) each axle's first row
    values: tuple[np.ndarray, ...]  # per axle (n_ch, n_b)
    phases: tuple[np.ndarray, ...] | None  # per axle (n_k, n_ch, n_b) complex, if kept
    win: Windows  # the axles' influence at every sample: what the phases are made of
    x_e_m: float
    om: np.ndarray  # (n_k,) the harmonics' wavenumbers (rad/m)
    dec: int
    extra_rows: np.ndarray  # (n_m, n_ch, n_rows) block means of the extra unknowns' columns
    extra_at: np.ndarray  # (n_m,) the values the residual was taken at
    extra_precision: np.ndarray  # (n_m,) of each about 0 (1 / its unit^2)

    @classmethod
    def build(cls, ax: RigidAxles, speeds_mps: np.ndarray, basis: Basis, sol: Solution,
              model: ProfileModel, extra: ExtraUnknowns | None = None) -> _System:
        x_ref = float(np.mean(basis.channel_x_m))
        adj = ax.adjusted(sol.shift_m, sol.speed_scale, x_ref)
        sp = np.asarray(speeds_mps, dtype=float) * sol.speed_scale
        win = basis.windows(adj, sp)
        r = np.nan_to_num(sol.residual)
        dec, n_s = model.decimate, r.shape[1]
        n_rows = -(-n_s // dec)
        used = np.asarray(sol.channel_used, dtype=bool)
        ones = _block_mean(np.ones((1, n_s)), 0, dec, n_rows)[1][0]
        # a block mean of n' <= dec white samples (the sum over dec) has variance
        # n' sigma^2 / dec^2
        w = np.where(used[:, None], 1.0 / (np.maximum(sol.noise, 1e-300)[:, None] ** 2
                                           * ones[None, :] / dec), 0.0)
        tau = ((np.arange(n_s) - 0.5 * (n_s - 1)) / n_s)[None]
        om = model.harmonics()
        x_e = float(np.max(basis.channel_x_m)) + model.lead_m
        means = [_block_mean(win.values[i], int(win.k0[i]), dec, n_rows)
                 for i in range(win.n_axles)]
        first, values = [f for f, _ in means], [v for _, v in means]
        n_ch = r.shape[0]
        extra_rows = (np.zeros((0, n_ch, n_rows)) if extra is None
                      else _block_mean(extra.columns, 0, dec, n_rows)[1])
        system = cls(sol, np.asarray(adj.offsets_m, dtype=float), sp,
                     _block_mean(r, 0, dec, n_rows)[1], w, ones,
                     _block_mean(tau, 0, dec, n_rows)[1][0], np.array(first, dtype=int),
                     tuple(values), None, win, x_e, om, dec, extra_rows,
                     np.zeros(0) if extra is None else np.asarray(extra.at, dtype=float),
                     np.zeros(0) if extra is None
                     else np.asarray(extra.prior_sd, dtype=float) ** -2.0)
        size = 16.0 * om.size * len(basis.channel_x_m) * sum(v.shape[-1] for v in values)
        if size > PHASE_CACHE_BYTES:
            return system
        return replace(system, phases=tuple(system.phase_rows(i, f, f + v.shape[-1])
                                            for i, (f, v) in enumerate(zip(first, values,
                                                                           strict=True))))

    def phase_rows(self, i: int, lo: int, hi: int) -> np.ndarray:
        """(n_k, n_ch, hi - lo) complex: axle ``i``'s block means of its influence times
        e^{i Omega (x - x_e)} over rows lo..hi (within its own rows)."""
        r0 = int(self.first[i])
        if self.phases is not None:
            return self.phases[i][:, :, lo - r0:hi - r0]
        return _phase_means(self.om, self.win.x_m[i] - self.x_e_m, self.win.values[i],
                            int(self.win.k0[i]), self.dec, lo, hi)

    def _chunks(self, model: ProfileModel, z: list[np.ndarray | None]
                ) -> Iterator[tuple[int, int, np.ndarray, np.ndarray]]:
        """The design's rows in chunks of `CHUNK_ROWS`: (first row, end row, the unknowns
        the chunk's rows see (indices: the loads of the axles over the zone in them, every
        harmonic, offset and drift), (n_cols, n_ch, rows) their columns). An axle's load
        is seen only while it is over the zone, so a long train's normal equations are
        summed over the few axles of each chunk, not all of them: the same sums less the
        products of zeros."""
        n_ch, n_rows = self.rows.shape
        n_ax = self.sol.loads_n.size
        n_k = model.harmonics().size
        last = self.first + np.array([v.shape[-1] for v in self.values], dtype=int)
        n_m = self.extra_rows.shape[0]
        rest = np.arange(n_ax, n_ax + 2 * n_k + 2 * n_ch + n_m)
        for c0 in range(0, n_rows, CHUNK_ROWS):
            c1 = min(n_rows, c0 + CHUNK_ROWS)
            seen = np.nonzero((last > c0) & (self.first < c1))[0]
            n_s = seen.size
            design = np.zeros((n_s + rest.size, n_ch, c1 - c0))
            for col, i in enumerate(seen):
                r0 = int(self.first[i])
                lo, hi = max(r0, c0), min(int(last[i]), c1)
                design[col, :, lo - c0:hi - c0] = self.values[i][:, lo - r0:hi - r0]
                if z[i] is not None:
                    # the force per unit (a_k, b_k): Re and Im of z e^{i Omega (x - x_e)}
                    f = z[i][:, None, None] * self.phase_rows(i, lo, hi)
                    design[n_s:n_s + n_k, :, lo - c0:hi - c0] += f.real
                    design[n_s + n_k:n_s + 2 * n_k, :, lo - c0:hi - c0] += f.imag
            for j in range(n_ch):
                design[n_s + 2 * n_k + j, j] = self.ones[c0:c1]
                design[n_s + 2 * n_k + n_ch + j, j] = self.drift[c0:c1]
            design[n_s + 2 * n_k + 2 * n_ch:] = self.extra_rows[:, :, c0:c1]
            yield c0, c1, np.r_[seen, rest], design

    def fit(self, model: ProfileModel, train_vehicles: Sequence[Vehicle | None],
            vehicle_of: np.ndarray, scale_loads_n: np.ndarray,
            rail: RailEvidence | None, *, by_axle: bool) -> ProfileSolution:
        """The two-pass posterior with every vehicle scaled to ``scale_loads_n`` (axle by
        axle with ``by_axle``: loads of a profile fit), the harmonics' prior the
        spectrum's and ``rail``'s."""
        sol = self.sol
        n_ch, n_rows = self.rows.shape
        n_ax = sol.loads_n.size
        n_c = 2 * model.harmonics().size
        n_m = self.extra_rows.shape[0]
        n_u = n_ax + n_c + 2 * n_ch + n_m
        z = _axle_functions(model, train_vehicles, vehicle_of, scale_loads_n, self.offsets_m,
                            self.speeds_mps, by_axle)
        n_data, rhs = np.zeros((n_u, n_u)), np.zeros(n_u)
        for c0, c1, cols, design in self._chunks(model, z):
            x_mat = design.reshape(cols.size, -1)
            xw = x_mat * self.w[:, c0:c1].ravel()
            n_data[np.ix_(cols, cols)] += xw @ x_mat.T
            rhs[cols] += xw @ self.rows[:, c0:c1].ravel()
        used = self.w.max(axis=1) > 0
        ci = np.arange(n_ax, n_ax + n_c)
        prec = 1.0 / model.prior_var()
        pinned = np.r_[n_ax + n_c + np.nonzero(~used)[0],
                       n_ax + n_c + n_ch + np.nonzero(~used)[0]]
        si = np.arange(n_u - n_m, n_u)

        def extra_prior(n_mat: np.ndarray, b: np.ndarray) -> None:
            # the extra unknowns' prior about 0, for their step from extra_at
            n_mat[si, si] += self.extra_precision
            b[si] -= self.extra_precision * self.extra_at

        def posterior(scale: float) -> tuple[np.ndarray, np.ndarray]:
            n_mat, b = n_data / scale, rhs / scale
            n_mat[ci, ci] += prec
            if rail is not None:
                n_mat[np.ix_(ci, ci)] += rail.precision
                b[ci] += rail.shift
            extra_prior(n_mat, b)
            n_mat[pinned, pinned] = 1.0
            return _inverse(n_mat), b

        def evidence(scale: float) -> RailEvidence:
            # the harmonics' likelihood, the other unknowns (flat, the extra ones at
            # their prior) integrated out: the Schur complement of the data's information
            n_mat, b = n_data / scale, rhs / scale
            extra_prior(n_mat, b)
            n_mat[pinned, pinned] = 1.0
            o = np.setdiff1d(np.arange(n_u), ci)
            g = _inverse(n_mat[np.ix_(o, o)]) @ n_mat[np.ix_(o, ci)]
            j = n_mat[np.ix_(ci, ci)] - n_mat[np.ix_(ci, o)] @ g
            return RailEvidence(0.5 * (j + j.T), b[ci] - g.T @ b[o], 1)

        n_inv, b = posterior(1.0)
        delta = n_inv @ b
        misfit = self.rows.copy()
        for c0, c1, cols, design in self._chunks(model, z):
            misfit[:, c0:c1] -= np.einsum("u,ucr->cr", delta[cols], design)
        dof = max(1, int(used.sum()) * n_rows - n_u)
        chi2 = float(np.sum(self.w * misfit**2) / dof)
        c = delta[ci]
        objective = chi2 * dof + float(np.sum(prec * c**2)) + float(
            np.sum(self.extra_precision * (self.extra_at + delta[si]) ** 2))
        if rail is not None:
            objective += float(c @ rail.precision @ c - 2.0 * c @ rail.shift)
        scale = correlation_samples(misfit, used) * max(chi2, 1.0)
        n_inv, b = posterior(scale)
        delta = n_inv @ b
        fitted = np.array([any(z[i] is not None for i in np.nonzero(vehicle_of == k)[0])
                           for k in range(len(train_vehicles))], dtype=bool)
        return ProfileSolution(sol.loads_n + delta[:n_ax], n_inv[:n_ax, :n_ax], delta[ci],
                               scale, objective, fitted, evidence(scale),
                               self.extra_at + delta[si], self,
                               (model, tuple(train_vehicles), vehicle_of))


def _inverse(n_mat: np.ndarray) -> np.ndarray:
    """The inverse of a symmetric positive definite ``n_mat``, scaled to a unit diagonal
    first: loads (N) and harmonics (m) are 1e9 apart."""
    d = 1.0 / np.sqrt(np.maximum(np.diag(n_mat), 1e-300))
    return d[:, None] * np.linalg.inv(d[:, None] * n_mat * d[None, :]) * d[None, :]


PROFILE_MIN_SPEED_MPS = SITE_LEARN_MAX_SPEED_MPS  # slower trains teach the site's track
# A fit is given what the site's other passages told of its rail counted as at most this
# many passages (`RailEvidence.worth`). On the development sites (2004-2011, 8 per rail
# class, 15-40 m/s, the day's 3-4 other profile-fitted trains), the wagons' mass error rms
# over the fit alone: 0.874 at full weight, 0.856 at half, 0.852 at a quarter.
SITE_RAIL_PASSAGES = 2.0


def knows_rail(rail: RailEvidence | None) -> bool:
    """Whether ``rail`` holds `SITE_RAIL_PASSAGES` passages' worth of a site's rail: what
    the dynamic table's ``profile`` errors are of fits given (fewer: ``profile_alone``)."""
    return rail is not None and rail.passages >= SITE_RAIL_PASSAGES
# The site keeps its rail's evidence over about this many passages (`learn_rail`: each
# new one counts 1, what was learnt before is scaled to this less one): a rail changes
# slowly (wear, settlement), and tamping changes it at once.
SITE_RAIL_MEMORY = 50.0


def learn_rail(known: RailEvidence | None, seen: RailEvidence | None,
               memory: float = SITE_RAIL_MEMORY) -> RailEvidence | None:
    """What a site knows of its rail after a passage that told ``seen`` (None: not
    profile-fitted), having known ``known``: the passages' evidence summed, the older
    kept at most ``memory`` - 1 passages' worth (an exponential memory)."""
    if seen is None:
        return known
    return seen if known is None else known.worth(memory - 1.0) + seen


def add_profile(st: StaticSolution, ax: RigidAxles, speeds_mps: np.ndarray, basis: Basis,
                sol: Solution, train_vehicles: Sequence[Vehicle | None],
                vehicle_of: np.ndarray, model: ProfileModel | None = None,
                min_speed_mps: float = PROFILE_MIN_SPEED_MPS, rail: RailEvidence | None = None,
                sensitivity: SiteSensitivity | None = None,
                site_prior: float = SolverOptions.site_prior
                ) -> tuple[StaticSolution, ProfileSolution | None]:
    """``st`` with the rail profile fit's loads (`profile_loads`, given the site's ``rail``)
    when the passage is faster than ``min_speed_mps`` (m/s, the mean of ``speeds_mps``): a
    slower train's dynamics are small (the zone averages them: docs/estimator.md) and it
    is the one that teaches the site's track (`learnt_site`); and unchanged when ``sol``
    kept no residual or the fit is singular. Second: the fit (its ``evidence``: what the
    passage told of the rail; None where it did not run).

    With ``sensitivity`` and a ``sol`` that fitted its own site (``sol.site``: a fast train
    at a site that has learnt nothing, `learnt_site.SiteSolve.untaught`), the sleepers'
    stiffnesses are unknowns of the profile fit too, about the nominal track at
    ``site_prior`` each (`ExtraUnknowns`): one passage's site fit on constant loads takes
    the part of the bounce that is alike at every axle for a pattern of stiffnesses
    (coherently over a long train of like wagons), and fitted together with the rail
    the bounce goes to the profile. On the field bench's training sites (3000-3007 per
    rail class, one train per speed after a 5 m/s one, no rail given), class 5, 20 m/s,
    realistic cells, the train mass rms on the own site fit 1.50 %, fitted jointly
    0.96 %, on the track the 5 m/s train taught 1.24 %; a Bo'Bo' and 30 Shimmns as a
    site's first train, 20 m/s, seed cells, -5.67 % and -1.32 % (docs/estimator.md). Given
    the site's rail, the learnt track does better than the joint fit, which is for the
    untaught passages only (`wim_estimator.estimate.weigh_static`).

    Where the solver refined the kinematics (``sol.shift_m``, ``sol.speed_scale``), they
    are unknowns of the profile fit too, about the counter's motion (`KINEMATICS_PRIOR_SD`):
    the refinement on constant loads takes the part of the bounce that is alike at every
    axle for a speed error, coherently over a long train of like wagons. A Bo'Bo' and 30
    Shimmns, class 5, 20 m/s, realistic cells, the counter exact: the solver's speed scale
    -0.70 % on the learnt track, the profile fit's +0.09 %, the train mass -3.24 % on the
    refinement and +0.50 % taken up again (docs/estimator.md). As for the stiffnesses, it
    is one Gauss-Newton step from the solver's fit (a 1 % speed scale moves an axle by
    3 cm at the zone's ends, against influence lines a metre wide)."""
    if float(np.mean(speeds_mps)) <= min_speed_mps or sol.residual.size == 0:
        return st, None
    try:
        fit = profile_loads(ax, speeds_mps, basis, sol, train_vehicles, vehicle_of, model,
                            rail, _extra_unknowns(ax, speeds_mps, basis, sol, sensitivity,
                                                  site_prior))
    except np.linalg.LinAlgError:
        return st, None  # a singular fit (an axle without samples): the others stand
    return replace(st, profile_loads_n=fit.loads_n, profile_fitted=fit.fitted), fit


# The kinematics' prior in a profile fit that takes them up again (`add_profile`): the
# counter's motion, to (shift m, speed scale) of this standard deviation. A regulariser
# more than a prior: the data pin both to 0.2-0.4 mm and 0.01-0.03 % (the long train of
# the docstring), and (0.02-1 m, 0.2-100 %) weigh it the same to 0.01 %.
KINEMATICS_PRIOR_SD = (0.1, 0.01)


def _extra_unknowns(ax: RigidAxles, speeds_mps: np.ndarray, basis: Basis, sol: Solution,
                    sensitivity: SiteSensitivity | None, site_prior: float
                    ) -> ExtraUnknowns | None:
    """What ``sol`` fitted on constant loads that a profile fit takes up again: its
    refined kinematics, and its own site fit's stiffnesses with ``sensitivity``
    (`add_profile`)."""
    parts = []
    if sensitivity is not None and sol.site is not None:
        n_m = sol.site_delta.size
        parts.append(ExtraUnknowns(site_columns(ax, speeds_mps, basis, sol, sensitivity),
                                   sol.site_delta, np.full(n_m, site_prior)))
    if sol.shift_m != 0.0 or sol.speed_scale != 1.0:
        parts.append(ExtraUnknowns(kinematic_columns(ax, speeds_mps, basis, sol),
                                   np.array([sol.shift_m, sol.speed_scale - 1.0]),
                                   np.array(KINEMATICS_PRIOR_SD)))
    return sum(parts[1:], parts[0]) if parts else None
