"""Track model against closed forms, conservation laws and independent computations."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse.linalg as spla

from wim_model import beam
from wim_model.track import (
    RailParams,
    SupportParams,
    TrackParams,
    TrackScales,
    build_track,
    free_rail_frequencies_hz,
    track_preset,
)
from wim_msgs_py.errors import RecordError

Q_N = 100e3


def _winkler(params: TrackParams) -> tuple[float, float]:
    """(k, beta) of the continuous foundation equivalent to the discrete supports."""
    k = params.support.static_stiffness_n_per_m / params.sleeper_spacing_m
    return k, (k / (4 * params.rail.E_pa * params.rail.I_m4)) ** 0.25


def _winkler_w(x: np.ndarray, q: float, k: float, b: float) -> np.ndarray:
    ax = np.abs(x)
    return q * b / (2 * k) * np.exp(-b * ax) * (np.cos(b * ax) + np.sin(b * ax))


def _rail_w(track, u: np.ndarray, x: np.ndarray) -> np.ndarray:
    dofs, n = track.rail_shape(np.asarray(x, dtype=float))
    return (n * u[dofs]).sum(axis=1)


# -- static response against the beam on an elastic foundation ---------------------------
def test_static_point_load_matches_winkler_closed_forms():
    p = track_preset("paper")
    track = build_track(p)
    k, b = _winkler(p)
    assert b == pytest.approx(1.36, abs=0.01)
    res = track.static_solve([(0.0, Q_N)])
    w0 = _rail_w(track, res.u, [0.0])[0]
    # Load over a sleeper: the discrete support is slightly stiffer there than the
    # smeared foundation (measured -0.42 %).
    assert w0 == pytest.approx(Q_N * b / (2 * k), rel=0.01)
    # Deflection line within 1 % of the peak everywhere.
    x = np.linspace(-6.0, 6.0, 241)
    err = np.abs(_rail_w(track, res.u, x) - _winkler_w(x, Q_N, k, b)).max()
    assert err < 0.01 * w0
    # Rail-seat loads: Zimmermann's F_i = Q a beta / 2 * eta(x_i) within 0.5 % of Q;
    # the largest one is the nearest sleeper's, about 41 %.
    a = p.sleeper_spacing_m
    zimmermann = a * k * _winkler_w(track.sleeper_x_m, Q_N, k, b)
    assert np.abs(res.support_force_n - zimmermann).max() < 0.005 * Q_N
    share = res.support_force_n.max() / Q_N
    assert share == pytest.approx(a * b / 2, abs=0.005)
    # The nearest 5 sleepers (-2a..2a) carry the load; the rest is a small uplift.
    near = np.abs(track.sleeper_x_m) < 2.5 * a
    assert res.support_force_n[near].sum() == pytest.approx(Q_N, rel=0.08)
    assert np.all(res.support_force_n[np.abs(track.sleeper_x_m) > 6 * a] < 0.001 * Q_N)


def test_static_load_between_sleepers_deflects_more_than_over_a_sleeper():
    track = build_track(track_preset("paper"))
    a = track.params.sleeper_spacing_m
    over = _rail_w(track, track.static_solve([(0.0, Q_N)]).u, [0.0])[0]
    mid = _rail_w(track, track.static_solve([(a / 2, Q_N)]).u, [a / 2])[0]
    k, b = _winkler(track.params)
    assert over < Q_N * b / (2 * k) < mid
    assert mid / over - 1 < 0.05


@pytest.mark.parametrize("preset", ["paper", "paper-timoshenko", "two-layer"])
def test_exact_equilibrium_of_support_forces(preset):
    track = build_track(track_preset(preset), perturb=(0.05, 0.10), seed=3)
    a = track.params.sleeper_spacing_m
    for loads in ([(0.0, Q_N)], [(0.37 * a, 7.3e4)], [(-4.1, 1e5), (2.0, 2.2e5), (5.55, 3e4)],
                  [(track.x_start_m, 5e4), (track.x_end_m, 5e4)]):
        res = track.static_solve(loads)
        total = sum(f for _, f in loads)
        assert abs(res.support_force_n.sum() - total) <= 1e-12 * total


def test_two_layer_pad_force_equals_ballast_force_statically():
    track = build_track(track_preset("two-layer"))
    res = track.static_solve([(1.3, Q_N)])
    s_dof = 2 * track.node_x_m.size + np.arange(track.sleeper_x_m.size)
    ballast = track.values.kt_n_per_m * res.u[s_dof]
    np.testing.assert_allclose(res.support_force_n, ballast, atol=1e-9 * Q_N)
    # Springs in series: the foundation of the two-layer track is kp kb / (kp + kb) / a.
    k, b = _winkler(track.params)
    w0 = _rail_w(track, track.static_solve([(0.0, Q_N)]).u, [0.0])[0]
    assert w0 == pytest.approx(Q_N * b / (2 * k), rel=0.01)


@pytest.mark.parametrize("preset", ["paper", "paper-timoshenko"])
def test_static_mesh_convergence(preset):
    coarse = track_preset(preset)
    fine = replace(coarse, elements_per_bay=2 * coarse.elements_per_bay)
    loads = [(0.0, Q_N), (1.0 / 3.0, Q_N)]
    out = []
    for p in (coarse, fine):
        track = build_track(p)
        res = track.static_solve(loads)
        out.append((res.support_force_n.max(), *_rail_w(track, res.u, [0.0, 1.0 / 3.0])))
    (f0, w0, w_in0), (f1, w1, w_in1) = out
    assert f0 == pytest.approx(f1, rel=1e-3)
    assert w0 == pytest.approx(w1, rel=1e-3)  # at a node
    # Under a load inside an element the interpolated deflection of the Timoshenko rail
    # misses the local shear kink F / (kappa G A) (measured 0.24 %); Euler-Bernoulli is exact.
    assert w_in0 == pytest.approx(w_in1, rel=1e-3 if preset == "paper" else 1e-2)


# -- strains ---------------------------------------------------------------------------
@pytest.mark.parametrize("preset", ["paper", "paper-timoshenko"])
def test_foot_bending_strain_and_shear_jump_under_a_load(preset):
    track = build_track(track_preset(preset))
    rail = track.params.rail
    a = track.params.sleeper_spacing_m
    x_load = 2 * a + track.element_length_m  # a node between two sleepers
    res = track.static_solve([(x_load, Q_N)])
    eps = (track.strain_operator([x_load], "bending") @ res.u)[0]
    # Sagging under the load: the foot is in tension; Winkler M = Q / (4 beta) within 15 %.
    _, b = _winkler(track.params)
    eps_winkler = Q_N / (4 * b) * rail.foot_distance_m / (rail.E_pa * rail.I_m4)
    assert eps > 0
    assert eps == pytest.approx(eps_winkler, rel=0.15)
    # Shear force jumps by the load across its point (exact for nodal loads).
    h = 1e-6
    gam = track.strain_operator([x_load - h, x_load + h], "shear") @ res.u
    v = gam * rail.I_m4 * rail.web_thickness_m * rail.G_pa / rail.first_moment_m3
    assert v[0] - v[1] == pytest.approx(Q_N, rel=1e-9)
    assert v[0] > 0 > v[1]


# -- free-free rail (seed Table 1) -----------------------------------------------------
def test_free_free_rail_euler_bernoulli_closed_form_and_ratios():
    rail = RailParams()
    f = free_rail_frequencies_hz(4.0, rail, 40, 3)
    beta_l = np.array([4.730041, 7.853205, 10.995608])
    exact = beta_l**2 / (2 * math.pi * 16.0) * math.sqrt(rail.E_pa * rail.I_m4 / rail.mass_per_m_kg)
    np.testing.assert_allclose(f, exact, rtol=1e-3)
    np.testing.assert_allclose(f / f[0], [1.0, 2.757, 5.404], rtol=5e-3)


def test_free_free_rail_timoshenko_lowers_higher_modes_most():
    eb = free_rail_frequencies_hz(4.0, RailParams(), 40, 3)
    ti = free_rail_frequencies_hz(4.0, RailParams(beam="timoshenko"), 40, 3)
    drop = 1 - ti / eb
    assert 0 < drop[0] < 0.03
    assert drop[0] < drop[1] < drop[2]
    assert 0.03 < drop[2] < 0.12  # Table 1: -5.5 % (343 -> 324 Hz); we find -9.7 %
    # Rigid in shear, only rotary inertia is left (Rayleigh beam): in between.
    stiff = free_rail_frequencies_hz(4.0, RailParams(beam="timoshenko", G_pa=1e16), 40, 3)
    assert np.all(ti < stiff) and np.all(stiff < eb)


def test_timoshenko_element_matches_simply_supported_closed_form():
    rail = RailParams(beam="timoshenko")
    length, ne = 4.0, 60
    le = length / ne
    ei, kga = rail.E_pa * rail.I_m4, rail.kappa * rail.G_pa * rail.A_m2
    rho_a = rail.mass_per_m_kg
    rho_i = rho_a / rail.A_m2 * rail.I_m4
    Ke, Me = beam.element_matrices(le, np.full(ne, ei), np.full(ne, kga), np.full(ne, rho_a),
                                   np.full(ne, rho_i))
    n = 2 * (ne + 1)
    K, M = np.zeros((n, n)), np.zeros((n, n))
    for e in range(ne):
        K[2 * e:2 * e + 4, 2 * e:2 * e + 4] += Ke[e]
        M[2 * e:2 * e + 4, 2 * e:2 * e + 4] += Me[e]
    keep = np.setdiff1d(np.arange(n), [0, n - 2])  # w = 0 at both ends
    lam = scipy.linalg.eigh(K[np.ix_(keep, keep)], M[np.ix_(keep, keep)], eigvals_only=True)
    for mode in (1, 2, 3):
        kw = mode * math.pi / length
        # w = W sin(kx), theta = T cos(kx): det [[kGA k^2 - rhoA w2, kGA k],
        #                                        [kGA k, EI k^2 + kGA - rhoI w2]] = 0
        c2 = rho_a * rho_i
        c1 = -(rho_a * (ei * kw**2 + kga) + rho_i * kga * kw**2)
        c0 = kga * kw**2 * (ei * kw**2 + kga) - (kga * kw) ** 2
        w2 = min(np.roots([c2, c1, c0]))
        assert lam[mode - 1] == pytest.approx(w2, rel=2e-3)


# -- the modelled length ---------------------------------------------------------------
def _moving_load_cell_response(track, x0_m: float, speed_mps: float, dt_s: float,
                               n_steps: int) -> np.ndarray:
    """Load-cell forces (n_instrumented, n_steps) under a 1 N load moving from x0 (Newmark,
    average acceleration), written here independently of the simulator."""
    M, C, K = track.M, track.C, track.K
    su, sv = track.load_cell_operator(track.instrumented_x_m)
    lu = spla.splu((K + 2 / dt_s * C + 4 / dt_s**2 * M).tocsc())
    u = np.zeros(track.n_dof)
    v = np.zeros(track.n_dof)
    acc = np.zeros(track.n_dof)
    out = np.empty((su.shape[0], n_steps))
    for i in range(n_steps):
        f = np.zeros(track.n_dof)
        dofs, n = track.rail_shape(np.array([x0_m + speed_mps * (i + 1) * dt_s]))
        np.add.at(f, dofs[0], n[0])
        rhs = f + M @ (4 / dt_s**2 * u + 4 / dt_s * v + acc) + C @ (2 / dt_s * u + v)
        u_new = lu.solve(rhs)
        v_new = 2 / dt_s * (u_new - u) - v
        acc = 4 / dt_s**2 * (u_new - u) - 4 / dt_s * v - acc
        u, v = u_new, v_new
        out[:, i] = su @ u + sv @ v
    return out


@pytest.mark.parametrize("preset", ["paper", "two-layer"])
def test_margin_criterion_and_doubling_it_changes_load_cells_by_less_than_0_1_percent(preset):
    p = track_preset(preset)
    _, b = _winkler(p)
    margin = p.margin_bays * p.sleeper_spacing_m
    assert math.exp(-b * margin) <= p.end_influence < math.exp(-b * (margin - 0.6))
    short = build_track(p)
    long = build_track(replace(p, margin_m=2 * margin))
    assert long.x_start_m == pytest.approx(2 * short.x_start_m)
    speed, dt = 20.0, 5e-4
    x0 = long.x_start_m
    n_steps = int((short.x_end_m - x0) / (speed * dt))
    r_short = _moving_load_cell_response(short, x0, speed, dt, n_steps)
    r_long = _moving_load_cell_response(long, x0, speed, dt, n_steps)
    peak = np.abs(r_long).max()
    assert peak == pytest.approx(p.sleeper_spacing_m * b / 2, abs=0.03)  # rail-seat share
    assert np.abs(r_short - r_long).max() < 1e-3 * peak
    assert abs(r_short.max() - r_long.max()) < 1e-3 * peak


# -- per-element parameters and perturbation -------------------------------------------
def test_perturbation_is_seeded_bounded_and_independent_per_element():
    p = track_preset("two-layer")
    nominal = build_track(p)
    a = build_track(p, perturb=(0.05, 0.10), seed=11)
    b = build_track(p, perturb=(0.05, 0.10), seed=11)
    c = build_track(p, perturb=(0.05, 0.10), seed=12)
    assert (a.K != b.K).nnz == 0 and (a.M != b.M).nnz == 0 and (a.C != b.C).nnz == 0
    assert (a.K != c.K).nnz > 0
    ratios = {}
    for name in ("ei_nm2", "mass_kg_per_m", "alpha_per_s", "beta_s", "mi_kg", "kt_n_per_m",
                 "ct_ns_per_m", "kp_n_per_m", "cp_ns_per_m"):
        r = getattr(a.values, name) / getattr(nominal.values, name)
        dev = np.abs(r - 1)
        assert np.all((dev >= 0.05 - 1e-12) & (dev <= 0.10 + 1e-12)), name
        assert np.any(r > 1) and np.any(r < 1), name
        ratios[name] = r
    # Independent draws: no two elements (or parameters) share one factor.
    assert np.unique(ratios["ei_nm2"]).size == ratios["ei_nm2"].size
    corr = np.corrcoef(ratios["kt_n_per_m"], ratios["ct_ns_per_m"])[0, 1]
    assert abs(corr) < 0.5


def test_explicit_scale_of_one_support_changes_only_that_support():
    p = track_preset("paper")
    scales_kt = np.ones(p.n_sleepers)
    scales_kt[5] = 2.0
    base = build_track(p)
    one = build_track(p, scales=TrackScales(kt=scales_kt))
    diff = (one.K - base.K).tocoo()
    assert diff.nnz == 1
    node_dof = 2 * int(np.argmin(np.abs(base.node_x_m - base.sleeper_x_m[5])))
    assert (diff.row[0], diff.col[0]) == (node_dof, node_dof)
    assert diff.data[0] == pytest.approx(p.support.kt_n_per_m)


def test_matrices_symmetric_and_rayleigh_damping_on_the_rail():
    p = track_preset("paper")
    track = build_track(p)
    for m in (track.M, track.C, track.K):
        assert abs(m - m.T).max() <= 1e-12 * abs(m).max()
    # Remove the supports: what is left of C is alpha M_rail + beta K_rail.
    ns = track.sleeper_x_m.size
    zero = np.full(ns, 1e-300)
    bare = build_track(p, scales=TrackScales(kt=zero, ct=zero, mi=zero))
    rail = p.rail
    expected = rail.alpha_per_s * bare.M + rail.beta_s * bare.K
    assert abs(bare.C - expected).max() <= 1e-9 * abs(bare.C).max()
    # Total mass: rail plus lumped sleeper masses (rigid translation).
    ones = np.zeros(track.n_dof)
    ones[track.rail_w_dofs] = 1.0
    total = ones @ (track.M @ ones)
    length = track.x_end_m - track.x_start_m
    assert total == pytest.approx(rail.mass_per_m_kg * length + p.support.mi_kg * ns, rel=1e-12)


# -- interpolation and operators -------------------------------------------------------
def test_rail_shape_partition_of_unity_and_zero_outside():
    track = build_track(track_preset("paper-timoshenko"))
    x = np.array([track.x_start_m - 0.1, track.x_start_m, 0.07, 3.3, track.x_end_m,
                  track.x_end_m + 1.0])
    dofs, n = track.rail_shape(x)
    inside = track.inside(x)
    np.testing.assert_array_equal(inside, [False, True, True, True, True, False])
    np.testing.assert_allclose(n[inside][:, [0, 2]].sum(axis=1), 1.0, rtol=1e-12)
    assert np.all(n[~inside] == 0)
    # A rigid translation of the rail is reproduced exactly.
    u = np.zeros(track.n_dof)
    u[track.rail_w_dofs] = 1e-3
    np.testing.assert_allclose((n * u[dofs]).sum(axis=1)[inside], 1e-3, rtol=1e-12)


def test_load_cell_operator_matches_static_support_forces_and_damping():
    for preset in ("paper", "two-layer"):
        track = build_track(track_preset(preset), perturb=(0.05, 0.1), seed=1)
        res = track.static_solve([(0.9, Q_N)])
        su, sv = track.load_cell_operator(track.instrumented_x_m)
        j = track.sleeper_index(track.instrumented_x_m)
        np.testing.assert_allclose(su @ res.u, res.support_force_n[j], rtol=1e-12)
        # A velocity field v gives Ct (one layer) or cp (two layers) times the relative speed.
        vel = np.zeros(track.n_dof)
        vel[track.rail_w_dofs] = 1.0
        damper = track.values.ct_ns_per_m if preset == "paper" else track.values.cp_ns_per_m
        np.testing.assert_allclose(sv @ vel, damper[j], rtol=1e-12)


def test_bad_input_names_the_field():
    with pytest.raises(RecordError, match=r"track\.rail\.E_pa"):
        build_track(TrackParams(rail=RailParams(E_pa=-1.0)))
    with pytest.raises(RecordError, match=r"track\.support\.cp_ns_per_m"):
        build_track(TrackParams(support=SupportParams(kp_n_per_m=1e8)))
    with pytest.raises(RecordError, match=r"track\.preset"):
        track_preset("nope")
    with pytest.raises(RecordError, match=r"scales\.kt"):
        build_track(track_preset("paper"), scales=TrackScales(kt=np.ones(3)))
    track = build_track(track_preset("paper"))
    with pytest.raises(RecordError, match="sleeper_x_m"):
        track.load_cell_operator([0.3])
