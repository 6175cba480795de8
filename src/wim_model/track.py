"""Finite-element model of one rail on discrete sleeper supports (seed section 2, Figure 8).

Rail
    UIC 60 (60E1) rail as a beam of Hermite (Euler-Bernoulli) or interdependent
    Timoshenko elements (`wim_model.beam`), two DOFs per node: vertical displacement w
    (m, positive DOWNWARD) and rotation theta (rad). Defaults are the seed's Table 2:
    E = 200 GPa (as the seed says; 210 GPa is the usual value), I = 3038 cm^4,
    A = 76.70 cm^2, 60.21 kg/m (EN 13674-1). Rayleigh damping of the RAIL elements
    only: [C_rail] = alpha [M_rail] + beta [K_rail], alpha = 30 1/s, beta = 0.003 s.
    Strains at the rail foot use the neutral-axis-to-foot distance e = I / W_foot =
    3038.3 / 375.5 cm = 0.0809 m (EN 13674-1 section modulus of 60E1 at the foot);
    web shear strain at the neutral axis is gamma = V Q / (I t G), web t = 16.5 mm,
    first moment of the area below the neutral axis Q ~ 240 cm^3 (our estimate from a
    simplified section: foot 150 x 20 mm plus web; EN 13674-1 does not tabulate Q).

Supports (one per sleeper, every ``a`` = 0.6 m, a sleeper under every bay boundary)
    One layer (seed Figure 8 / Table 2, Kisilowski's model): the sleeper DOF coincides
    with the rail node above it (the rail is pinned on the sleeper); the sleeper mass
    Mi = 10 kg is lumped at that node; Kt = 50 MN/m and Ct = 250 kN s/m connect it to
    the ground. The LOAD-CELL force in the one-layer model is the support reaction
    Kt w + Ct dw/dt (the force the sleeper passes to the ballast, which is what
    balances the axle load; statically it equals the rail-seat load).
    Two layers: rail pad kp, cp between the rail node and a separate sleeper mass DOF
    ms; ballast kt, ct from the sleeper to the ground. The LOAD-CELL force in the
    two-layer model is the rail-seat (pad) force kp (w_rail - w_sleeper) + cp d/dt
    (w_rail - w_sleeper). The published set used by the ``two-layer`` preset (pad
    200 MN/m, 28 kN s/m; ballast 40 MN/m, 47 kN s/m; B90 sleeper 355 kg) is taken per
    rail seat with HALF the sleeper mass (177.5 kg): the sleeper is shared by two rails.

Geometry (site frame)
    x = 0 at the first instrumented sleeper, travel in +x; instrumented sleepers at
    0, a, ..., (n-1) a. The modelled rail extends a margin L_m beyond them on each side
    (free rail ends, each on a sleeper). Criterion for L_m: the static influence of a
    load on a beam on a Winkler foundation of modulus k = k_support / a decays as
    exp(-beta x), beta = (k / 4 EI)^(1/4); L_m is the smallest whole number of bays with
    exp(-beta L_m) <= ``end_influence`` (default 1e-6, about 10.2 m for the paper track).
    Loads that enter at an end then disturb the instrumented section by less than
    1e-6 of their static effect, and the end's stiffness defect does not reach it.
    At train speeds (far below the critical speed ~870 m/s) the entry transient is
    damped within a few sleeper bays, well inside this margin; the tests check that
    doubling L_m changes the moving-load response of the load cells by < 0.1 %.

Accuracy
    Euler-Bernoulli: nodal values are exact for point loads and the Hermite interpolation
    is exact between nodes too (cubic between loads). Timoshenko: nodal values and support
    forces are exact; the deflection interpolated under a point load INSIDE an element
    misses the local shear kink F / (kappa G A) (up to about 1 % at 0.15 m elements).

Element by element
    Every beam element (EI, mass per length, kappa G A, alpha, beta) and every support
    (Mi, Kt, Ct, and kp, cp for two layers) can be scaled one by one (`TrackScales`), and
    ``perturb=(lo, hi)`` multiplies each of them independently by 1 +/- u, u uniform in
    [lo, hi], random sign (seed 4.2: 5-10 %), drawn from numpy ``default_rng(seed)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from wim_model import beam
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import (
    BEAM_TYPES,
    RailParams,
    SiteInfo,
    SupportParams,
    TrackInfo,
    check_nonneg,
    check_on_sleepers,
    check_positive,
)

_X_TOL_M = 1e-6  # tolerance when matching a requested sleeper position to a modelled one


@dataclass(frozen=True)
class TrackParams:
    """The modelled line: rail, supports, layout, mesh and end margin.

    Attributes
    ----------
    rail, support : `RailParams`, `SupportParams` (the same for every sleeper before scaling).
    sleeper_spacing_m : distance a between sleepers (m).
    elements_per_bay : beam elements between two sleepers.
    n_instrumented : instrumented sleepers at x = 0, a, ..., (n-1) a.
    margin_m : modelled rail beyond the instrumented section on each side (m), rounded up
        to whole bays; None = the end criterion of the module docstring.
    end_influence : the criterion's bound on exp(-beta L_m).
    """

    rail: RailParams = field(default_factory=RailParams)
    support: SupportParams = field(default_factory=SupportParams)
    sleeper_spacing_m: float = 0.6
    elements_per_bay: int = 4
    n_instrumented: int = 10
    margin_m: float | None = None
    end_influence: float = 1e-6

    def validate(self, path: str = "track") -> None:
        """Raise RecordError naming ``path.field`` for any unusable value."""
        self.rail.validate(f"{path}.rail")
        self.support.validate(f"{path}.support")
        check_positive(f"{path}.sleeper_spacing_m", self.sleeper_spacing_m)
        for name in ("elements_per_bay", "n_instrumented"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise RecordError(f"{path}.{name}", f"must be an integer >= 1, got {v!r}")
        if self.margin_m is not None:
            check_nonneg(f"{path}.margin_m", self.margin_m)
        if not (0 < self.end_influence < 1):
            raise RecordError(f"{path}.end_influence",
                              f"must be in (0, 1), got {self.end_influence!r}")

    @classmethod
    def from_info(cls, info: TrackInfo, n_instrumented: int = 10) -> TrackParams:
        """The model of a site's physical track (default mesh and end margin)."""
        return cls(rail=info.rail, support=info.support,
                   sleeper_spacing_m=info.sleeper_spacing_m, n_instrumented=n_instrumented)

    @property
    def info(self) -> TrackInfo:
        """The physical parameters as the site description carries them."""
        return TrackInfo(rail=self.rail, support=self.support,
                         sleeper_spacing_m=self.sleeper_spacing_m)

    @classmethod
    def for_site(cls, site: SiteInfo) -> TrackParams:
        """The nominal track of ``site``: its ``track``, else its ``track_preset``, with
        the instrumented section spanning every load cell.

        Raises RecordError naming ``site.track_preset`` for an unknown preset and
        ``site.channels[i].x_m`` for a load cell that is not on a sleeper.

        Example
        -------
        >>> from wim_msgs_py.records import ChannelInfo, SiteInfo, TrackInfo
        >>> site = SiteInfo("s", (ChannelInfo("a", 0.0), ChannelInfo("b", 3.25)), 1000.0,
        ...                 track_preset=None, track=TrackInfo(sleeper_spacing_m=0.65))
        >>> TrackParams.for_site(site).n_instrumented
        6
        """
        if site.track is not None:
            info = site.track
        else:
            try:
                info = track_preset(site.track_preset).info
            except RecordError as e:
                raise RecordError("site.track_preset", e.reason) from None
        check_on_sleepers(site.channels, info.sleeper_spacing_m)
        xs = [c.x_m for c in site.channels if c.kind == "load_cell"] or [0.0]
        return cls.from_info(info, round(max(xs) / info.sleeper_spacing_m) + 1)

    @property
    def winkler_beta_per_m(self) -> float:
        """beta = (k / 4 EI)^(1/4) of the equivalent continuous foundation k = k_support / a."""
        k = self.support.static_stiffness_n_per_m / self.sleeper_spacing_m
        return (k / (4.0 * self.rail.E_pa * self.rail.I_m4)) ** 0.25

    @property
    def margin_bays(self) -> int:
        """Whole sleeper bays modelled beyond each end of the instrumented section."""
        a = self.sleeper_spacing_m
        length = (math.log(1.0 / self.end_influence) / self.winkler_beta_per_m
                  if self.margin_m is None else self.margin_m)
        return max(1, math.ceil(length / a - 1e-9))

    @property
    def n_sleepers(self) -> int:
        """Every modelled sleeper (instrumented plus both margins)."""
        return self.n_instrumented + 2 * self.margin_bays

    @property
    def n_elements(self) -> int:
        """Beam elements of the modelled rail."""
        return (self.n_sleepers - 1) * self.elements_per_bay


TRACK_PRESETS: dict[str, TrackParams] = {
    "paper": TrackParams(),
    "paper-timoshenko": TrackParams(rail=RailParams(beam="timoshenko")),
    "paper-30": TrackParams(n_instrumented=30),
    "two-layer": TrackParams(support=SupportParams(
        mi_kg=355.0 / 2, kt_n_per_m=40e6, ct_ns_per_m=47e3,
        kp_n_per_m=200e6, cp_ns_per_m=28e3)),
}


def track_preset(name: str) -> TrackParams:
    """Named track parameter sets.

    ``paper``: seed Table 2 (one layer, Euler-Bernoulli). ``paper-timoshenko``: the same
    with a Timoshenko rail (kappa = 0.34, G = 77 GPa). ``two-layer``: pad 200 MN/m,
    28 kN s/m; half a 355 kg B90 sleeper per rail seat; ballast 40 MN/m, 47 kN s/m.
    ``paper-30``: ``paper`` with 30 instrumented sleepers (longer weighing zones).
    """
    if name not in TRACK_PRESETS:
        raise RecordError("track.preset",
                          f"unknown preset {name!r}; known: {sorted(TRACK_PRESETS)}")
    return TRACK_PRESETS[name]


_BEAM_FIELDS = ("ei", "mass", "kga", "alpha", "beta")
_SUPPORT_FIELDS = ("mi", "kt", "ct", "kp", "cp")


@dataclass(frozen=True)
class TrackScales:
    """Multipliers of the nominal values, one per element (None = all ones).

    Beam elements, arrays shaped (n_elements,): ``ei`` (EI), ``mass`` (rho A and rho I),
    ``kga`` (kappa G A), ``alpha``, ``beta``. Supports, arrays shaped (n_sleepers,) in
    order of x: ``mi``, ``kt``, ``ct``, ``kp``, ``cp`` (the last two only act on a
    two-layer support). `TrackParams.n_elements` and ``n_sleepers`` give the sizes.
    """

    ei: np.ndarray | None = None
    mass: np.ndarray | None = None
    kga: np.ndarray | None = None
    alpha: np.ndarray | None = None
    beta: np.ndarray | None = None
    mi: np.ndarray | None = None
    kt: np.ndarray | None = None
    ct: np.ndarray | None = None
    kp: np.ndarray | None = None
    cp: np.ndarray | None = None

    def resolved(self, n_elements: int, n_sleepers: int, path: str = "scales") -> dict:
        """Every multiplier as a float array of the right size, checked (> 0, finite)."""
        out = {}
        for f in fields(self):
            n = n_elements if f.name in _BEAM_FIELDS else n_sleepers
            v = getattr(self, f.name)
            arr = np.ones(n) if v is None else np.asarray(v, dtype=float)
            if arr.shape != (n,):
                raise RecordError(f"{path}.{f.name}", f"must have shape ({n},), got {arr.shape}")
            if not np.all(np.isfinite(arr) & (arr > 0)):
                raise RecordError(f"{path}.{f.name}", "every multiplier must be finite and > 0")
            out[f.name] = arr
        return out


def perturbation_scales(n_elements: int, n_sleepers: int, lo: float, hi: float,
                        seed: int | None) -> TrackScales:
    """Independent multipliers 1 +/- u, u ~ U[lo, hi], random sign, for every element.

    Drawn from ``numpy.random.default_rng(seed)`` in the field order of `TrackScales`.
    """
    if not (0 <= lo <= hi < 1):
        raise RecordError("track.perturb", f"need 0 <= lo <= hi < 1, got ({lo!r}, {hi!r})")
    rng = np.random.default_rng(seed)
    vals = {}
    for f in fields(TrackScales):
        n = n_elements if f.name in _BEAM_FIELDS else n_sleepers
        u = rng.uniform(lo, hi, n)
        sign = rng.choice((-1.0, 1.0), n)
        vals[f.name] = 1.0 + sign * u
    return TrackScales(**vals)


@dataclass(frozen=True)
class ElementValues:
    """Per-element values a model was built with (after scaling), SI units.

    Beam, (n_elements,): ``ei_nm2``, ``mass_kg_per_m``, ``kga_n`` (inf for
    Euler-Bernoulli), ``alpha_per_s``, ``beta_s``. Supports, (n_sleepers,): ``mi_kg``,
    ``kt_n_per_m``, ``ct_ns_per_m``, ``kp_n_per_m``, ``cp_ns_per_m`` (NaN for one layer).
    """

    ei_nm2: np.ndarray
    mass_kg_per_m: np.ndarray
    kga_n: np.ndarray
    alpha_per_s: np.ndarray
    beta_s: np.ndarray
    mi_kg: np.ndarray
    kt_n_per_m: np.ndarray
    ct_ns_per_m: np.ndarray
    kp_n_per_m: np.ndarray
    cp_ns_per_m: np.ndarray


@dataclass(frozen=True)
class StaticResult:
    """Static solution: ``u`` (n_dof,) displacements (m, rad); ``support_force_n``
    (n_sleepers,) the load-cell force of every modelled sleeper (N, positive = compression)."""

    u: np.ndarray
    support_force_n: np.ndarray


class TrackModel:
    """Assembled finite-element model of the track (read-only).

    DOFs: rail node i has w at ``2 i`` and theta at ``2 i + 1``; for two layers the
    sleeper mass of sleeper j follows at ``2 n_nodes + j``. ``M``, ``C``, ``K`` are
    symmetric scipy.sparse CSC matrices over all DOFs (do not modify them).
    """

    def __init__(self, params: TrackParams, values: ElementValues) -> None:
        self._params = params
        a = params.sleeper_spacing_m
        epb = params.elements_per_bay
        self._le = a / epb
        ns = params.n_sleepers
        self._x_start = -params.margin_bays * a
        self._sleeper_x = self._x_start + a * np.arange(ns)
        n_nodes = params.n_elements + 1
        self._node_x = self._x_start + self._le * np.arange(n_nodes)
        self._sleeper_node = epb * np.arange(ns)
        self._values = values
        rail = params.rail
        timo = rail.timoshenko
        self._phi = beam.phi_of(self._le, values.ei_nm2, values.kga_n if timo else None)
        two = params.support.layers == 2
        self._n_dof = 2 * n_nodes + (ns if two else 0)
        self._M, self._C, self._K = self._assemble(timo, two)
        self._lu = None

    def _assemble(self, timo: bool, two: bool) -> tuple[sp.csc_matrix, ...]:
        v, rail = self._values, self._params.rail
        ne = self._params.n_elements
        rho_i = v.mass_kg_per_m / rail.A_m2 * rail.I_m4 if timo else None
        Ke, Me = beam.element_matrices(self._le, v.ei_nm2, v.kga_n if timo else None,
                                       v.mass_kg_per_m, rho_i)
        Ce = v.alpha_per_s[:, None, None] * Me + v.beta_s[:, None, None] * Ke
        dofs = 2 * np.arange(ne)[:, None] + np.arange(4)[None, :]
        rows = np.repeat(dofs, 4, axis=1).ravel()
        cols = np.tile(dofs, (1, 4)).ravel()
        n = self._n_dof
        ns = self._sleeper_x.size
        w_dof = 2 * self._sleeper_node
        if two:
            s_dof = 2 * (ne + 1) + np.arange(ns)
            sup_r = np.concatenate([w_dof, s_dof, w_dof, s_dof, s_dof])
            sup_c = np.concatenate([w_dof, s_dof, s_dof, w_dof, s_dof])

            def sup(upper: np.ndarray, lower: np.ndarray) -> np.ndarray:
                return np.concatenate([upper, upper, -upper, -upper, lower])

            k_sup = sup(v.kp_n_per_m, v.kt_n_per_m)
            c_sup = sup(v.cp_ns_per_m, v.ct_ns_per_m)
            m_r, m_c, m_sup = s_dof, s_dof, v.mi_kg
        else:
            sup_r = sup_c = w_dof
            k_sup, c_sup = v.kt_n_per_m, v.ct_ns_per_m
            m_r, m_c, m_sup = w_dof, w_dof, v.mi_kg

        def build(elem: np.ndarray, r2: np.ndarray, c2: np.ndarray,
                  d2: np.ndarray) -> sp.csc_matrix:
            mat = sp.coo_matrix(
                (np.concatenate([elem.ravel(), d2]),
                 (np.concatenate([rows, r2]), np.concatenate([cols, c2]))), shape=(n, n)).tocsc()
            mat.sum_duplicates()
            return mat

        return (build(Me, m_r, m_c, m_sup), build(Ce, sup_r, sup_c, c_sup),
                build(Ke, sup_r, sup_c, k_sup))

    # -- read-only attributes -------------------------------------------------------------
    @property
    def params(self) -> TrackParams:
        """The parameters the model was built from (nominal, before scaling)."""
        return self._params

    @property
    def values(self) -> ElementValues:
        """The per-element values used (after scaling / perturbation)."""
        return self._values

    @property
    def n_dof(self) -> int:
        """Number of DOFs."""
        return self._n_dof

    @property
    def M(self) -> sp.csc_matrix:  # noqa: N802 (the textbook names)
        """Mass matrix (kg, kg m^2)."""
        return self._M

    @property
    def C(self) -> sp.csc_matrix:  # noqa: N802 (the textbook names)
        """Damping matrix: Rayleigh on the rail elements plus the support dampers."""
        return self._C

    @property
    def K(self) -> sp.csc_matrix:  # noqa: N802 (the textbook names)
        """Stiffness matrix: rail elements plus the support springs."""
        return self._K

    @property
    def node_x_m(self) -> np.ndarray:
        """(n_nodes,) rail node positions, site frame (m)."""
        return self._node_x

    @property
    def sleeper_x_m(self) -> np.ndarray:
        """(n_sleepers,) every modelled sleeper, site frame (m)."""
        return self._sleeper_x

    @property
    def instrumented_x_m(self) -> np.ndarray:
        """(n_instrumented,) the instrumented sleepers 0, a, ... (m)."""
        a = self._params.sleeper_spacing_m
        return a * np.arange(self._params.n_instrumented, dtype=float)

    @property
    def x_start_m(self) -> float:
        """First rail node (left rail end), site frame (m)."""
        return float(self._node_x[0])

    @property
    def x_end_m(self) -> float:
        """Last rail node (right rail end), site frame (m)."""
        return float(self._node_x[-1])

    @property
    def element_length_m(self) -> float:
        """Beam element length (m)."""
        return self._le

    @property
    def rail_w_dofs(self) -> np.ndarray:
        """(n_nodes,) DOF index of the vertical displacement of each rail node."""
        return 2 * np.arange(self._node_x.size)

    # -- interpolation --------------------------------------------------------------------
    def inside(self, x_m: np.ndarray) -> np.ndarray:
        """(k,) bool: position lies on the modelled rail [x_start_m, x_end_m]."""
        x = np.atleast_1d(np.asarray(x_m, dtype=float))
        return (x >= self._node_x[0]) & (x <= self._node_x[-1])

    def _locate(self, x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        x = np.atleast_1d(np.asarray(x_m, dtype=float))
        ok = self.inside(x)
        ne = self._params.n_elements
        e = np.clip(np.floor((x - self._node_x[0]) / self._le).astype(np.int64), 0, ne - 1)
        e = np.where(ok, e, 0)
        xi = np.where(ok, (x - self._node_x[e]) / self._le, 0.0)
        dofs = 2 * e[:, None] + np.arange(4)[None, :]
        return dofs, xi, e, ok

    def _shape(self, x_m: np.ndarray, which: str) -> tuple[np.ndarray, np.ndarray]:
        dofs, xi, e, ok = self._locate(x_m)
        n = getattr(beam.shape(xi, self._le, self._phi[e]), which)
        return dofs, np.where(ok[:, None], n, 0.0)

    def rail_shape(self, x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interpolation of the vertical rail displacement at positions ``x_m``.

        Parameters
        ----------
        x_m : (k,) positions, site frame (m).

        Returns
        -------
        dofs : (k, 4) int DOF indices; n : (k, 4) weights, so that
            w(x_k) = sum_j n[k, j] u[dofs[k, j]] (m, downward), and a downward force F at
            x_k has the consistent nodal loads n[k] * F on dofs[k]. Positions outside
            [x_start_m, x_end_m] (see `inside`) get zero weights (dofs 0..3), so a moving
            load simply has no effect before it enters or after it leaves the model.
        """
        return self._shape(x_m, "w")

    def rail_shape_dx(self, x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Like `rail_shape` for the slope dw/dx (1)."""
        return self._shape(x_m, "dw")

    def rail_shape_dx2(self, x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Like `rail_shape` for the bending curvature d(theta)/dx (1/m); = w'' for
        Euler-Bernoulli. The bending moment (sagging positive) is -EI times it."""
        return self._shape(x_m, "dtheta")

    def rail_shape_dx3(self, x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Like `rail_shape` for d^2(theta)/dx^2 (1/m^2), = w''' for Euler-Bernoulli; the
        shear force V = dM/dx is -EI times it (constant within an element)."""
        return self._shape(x_m, "d2theta")

    def _rows(self, dofs: np.ndarray, n: np.ndarray) -> sp.csr_matrix:
        k = dofs.shape[0]
        return sp.csr_matrix((n.ravel(), (np.repeat(np.arange(k), 4), dofs.ravel())),
                             shape=(k, self._n_dof))

    def strain_operator(self, x_m: Sequence[float] | np.ndarray, kind: str) -> sp.csr_matrix:
        """Rows S so that strain = S @ u at gauge positions ``x_m`` (k,) -> (k, n_dof).

        ``bending``: longitudinal strain at the bottom of the rail foot, tension positive:
        -e_foot d(theta)/dx. ``shear``: engineering shear strain of the web at the neutral
        axis, V Q / (I t G) with V = dM/dx the shear force (positive on the side of a load
        towards -x, i.e. where the moment rises towards the load). Positions must lie on
        the modelled rail.
        """
        x = np.atleast_1d(np.asarray(x_m, dtype=float))
        if not np.all(self.inside(x)):
            raise RecordError("strain_operator.x_m", "every gauge must lie on the modelled rail")
        rail = self._params.rail
        if kind == "bending":
            dofs, n = self.rail_shape_dx2(x)
            return self._rows(dofs, -rail.foot_distance_m * n)
        if kind == "shear":
            dofs, n = self.rail_shape_dx3(x)
            e = self._locate(x)[2]
            ei = self._values.ei_nm2[e]
            fac = -ei * rail.first_moment_m3 / (rail.I_m4 * rail.web_thickness_m * rail.G_pa)
            return self._rows(dofs, fac[:, None] * n)
        raise RecordError("strain_operator.kind", f"must be 'bending' or 'shear', got {kind!r}")

    # -- supports -------------------------------------------------------------------------
    def sleeper_index(self, sleeper_x_m: Sequence[float] | np.ndarray) -> np.ndarray:
        """(k,) index into `sleeper_x_m` of each requested sleeper position."""
        x = np.atleast_1d(np.asarray(sleeper_x_m, dtype=float))
        idx = np.clip(np.searchsorted(self._sleeper_x, x), 0, self._sleeper_x.size - 1)
        left = np.clip(idx - 1, 0, None)
        idx = np.where(np.abs(self._sleeper_x[left] - x) < np.abs(self._sleeper_x[idx] - x),
                       left, idx)
        bad = np.abs(self._sleeper_x[idx] - x) > _X_TOL_M
        if np.any(bad):
            raise RecordError("sleeper_x_m", f"no modelled sleeper at x = {x[bad].tolist()} m")
        return idx

    def load_cell_operator(self, sleeper_x_m: Sequence[float] | np.ndarray
                           ) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """(Su, Sv), each (k, n_dof): load-cell force (N, compression positive) of the
        sleepers at ``sleeper_x_m`` is Su @ u + Sv @ v (u displacements, v velocities).

        One layer: Kt w + Ct dw/dt at the rail node. Two layers: the pad force
        kp (w_rail - w_sleeper) + cp (dw_rail/dt - dw_sleeper/dt).
        """
        j = self.sleeper_index(sleeper_x_m)
        k = j.size
        v = self._values
        w_dof = 2 * self._sleeper_node[j]
        if self._params.support.layers == 1:
            r, c = np.arange(k), w_dof
            ku, cv = v.kt_n_per_m[j], v.ct_ns_per_m[j]
        else:
            s_dof = 2 * self._node_x.size + j
            r = np.concatenate([np.arange(k)] * 2)
            c = np.concatenate([w_dof, s_dof])
            ku = np.concatenate([v.kp_n_per_m[j], -v.kp_n_per_m[j]])
            cv = np.concatenate([v.cp_ns_per_m[j], -v.cp_ns_per_m[j]])
        shape = (k, self._n_dof)
        return sp.csr_matrix((ku, (r, c)), shape=shape), sp.csr_matrix((cv, (r, c)), shape=shape)

    # -- static ---------------------------------------------------------------------------
    def load_vector(self, loads: Sequence[tuple[float, float]]) -> np.ndarray:
        """(n_dof,) consistent nodal loads of downward point forces ``(x_m, force_n)``."""
        f = np.zeros(self._n_dof)
        if len(loads) == 0:
            return f
        arr = np.asarray(loads, dtype=float).reshape(-1, 2)
        if not np.all(self.inside(arr[:, 0])):
            raise RecordError("loads.x_m", "every static load must lie on the modelled rail")
        dofs, n = self.rail_shape(arr[:, 0])
        np.add.at(f, dofs.ravel(), (n * arr[:, 1:2]).ravel())
        return f

    def static_solve(self, loads: Sequence[tuple[float, float]]) -> StaticResult:
        """Static response to downward point loads ``(x_m, force_n)`` (K u = f)."""
        if self._lu is None:
            self._lu = spla.splu(self._K)
        u = self._lu.solve(self.load_vector(loads))
        su, _ = self.load_cell_operator(self._sleeper_x)
        return StaticResult(u=u, support_force_n=su @ u)


def build_track(params: TrackParams, *, perturb: tuple[float, float] | None = None,
                seed: int | None = None, scales: TrackScales | None = None) -> TrackModel:
    """Assemble the track model of ``params``.

    Parameters
    ----------
    params : nominal parameters (validated here).
    perturb : (lo, hi): multiply every beam and support element value independently by
        1 +/- u, u ~ U[lo, hi], random sign (seed 4.2 uses (0.05, 0.10)).
    seed : seed of ``numpy.random.default_rng`` for ``perturb``.
    scales : explicit per-element multipliers (applied before ``perturb``).
    """
    params.validate()
    ne, ns = params.n_elements, params.n_sleepers
    s = (scales or TrackScales()).resolved(ne, ns)
    if perturb is not None:
        lo, hi = perturb
        p = perturbation_scales(ne, ns, lo, hi, seed).resolved(ne, ns)
        s = {k: s[k] * p[k] for k in s}
    rail, sup = params.rail, params.support
    two = sup.layers == 2
    nan = np.full(ns, np.nan)
    values = ElementValues(
        ei_nm2=rail.E_pa * rail.I_m4 * s["ei"],
        mass_kg_per_m=rail.mass_per_m_kg * s["mass"],
        kga_n=(rail.kappa * rail.G_pa * rail.A_m2 * s["kga"] if rail.timoshenko
               else np.full(ne, np.inf)),
        alpha_per_s=rail.alpha_per_s * s["alpha"],
        beta_s=rail.beta_s * s["beta"],
        mi_kg=sup.mi_kg * s["mi"],
        kt_n_per_m=sup.kt_n_per_m * s["kt"],
        ct_ns_per_m=sup.ct_ns_per_m * s["ct"],
        kp_n_per_m=sup.kp_n_per_m * s["kp"] if two else nan,
        cp_ns_per_m=sup.cp_ns_per_m * s["cp"] if two else nan.copy(),
    )
    for f in fields(values):
        getattr(values, f.name).setflags(write=False)
    return TrackModel(params, values)


def free_rail_frequencies_hz(length_m: float, rail: RailParams, n_elements: int,
                             n_modes: int) -> np.ndarray:
    """Bending eigenfrequencies (Hz) of a free-free rail, rigid-body modes dropped.

    Parameters
    ----------
    length_m : rail length (m). rail : section, material and ``beam`` type (damping unused).
    n_elements : beam elements. n_modes : number of flexible modes returned, (n_modes,).
    """
    rail.validate()
    check_positive("length_m", length_m)
    le = length_m / n_elements
    ei = np.full(n_elements, rail.E_pa * rail.I_m4)
    m = np.full(n_elements, rail.mass_per_m_kg)
    kga = np.full(n_elements, rail.kappa * rail.G_pa * rail.A_m2) if rail.timoshenko else None
    rho_i = m / rail.A_m2 * rail.I_m4 if rail.timoshenko else None
    Ke, Me = beam.element_matrices(le, ei, kga, m, rho_i)
    n = 2 * (n_elements + 1)
    K = np.zeros((n, n))
    M = np.zeros((n, n))
    for e in range(n_elements):
        K[2 * e:2 * e + 4, 2 * e:2 * e + 4] += Ke[e]
        M[2 * e:2 * e + 4, 2 * e:2 * e + 4] += Me[e]
    lam = scipy.linalg.eigh(K, M, eigvals_only=True)
    return np.sqrt(np.clip(lam[2:2 + n_modes], 0.0, None)) / (2.0 * math.pi)


__all__ = [
    "BEAM_TYPES",
    "TRACK_PRESETS",
    "ElementValues",
    "RailParams",
    "StaticResult",
    "SupportParams",
    "TrackInfo",
    "TrackModel",
    "TrackParams",
    "TrackScales",
    "build_track",
    "free_rail_frequencies_hz",
    "perturbation_scales",
    "track_preset",
]
