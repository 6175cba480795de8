"""Vehicle-track dynamics: convergence, the seed's model comparisons (Figures 11, 12),
closed forms, unilateral contact, motion, determinism."""

import dataclasses

import numpy as np
import pytest

from wim_model.simulate import Motion, Probes, simulate
from wim_model.track import build_track, track_preset
from wim_model.vehicles import Train, WheelFlat, paper8_train, shimmns
from wim_msgs_py.records import G_MPS2

CELLS = Probes(sleeper_x_m=(0.0, 1.2, 2.4, 3.6, 5.4))


@pytest.fixture(scope="module")
def track():
    return build_track(track_preset("paper"))


def _one_axle_train():
    veh = dataclasses.replace(shimmns("loaded"), axle_offsets_m=(1.0,),
                              axle_loads_n=(22.5e3 * G_MPS2,), left_share=(0.5,))
    return Train((veh,))


@pytest.mark.parametrize("model", ["a", "e"])
def test_halving_element_length_and_step_changes_peak_force_below_half_percent(model):
    train = Train((shimmns("loaded"),))
    motion = Motion(20.0, 0.0, -12.0)
    peaks = []
    for epb, dt in ((4, 1e-3), (8, 5e-4)):
        tr = build_track(dataclasses.replace(track_preset("paper"), elements_per_bay=epb))
        r = simulate(tr, train, motion, model=model, probes=CELLS, dt_s=dt)
        peaks.append(r.sleeper_force_n.max())
    change = abs(peaks[1] - peaks[0]) / peaks[1]
    print(f"model {model}: peak {peaks[0]:.1f} -> {peaks[1]:.1f} N, change {100 * change:.4f} %")
    assert change < 5e-3


def test_fig11_models_a_to_d_give_nearly_the_same_rail_foot_stress(track):
    """Seed Figure 11: one axle at 18 m/s on a smooth track, sigma = E eps at the foot."""
    e_pa = track.params.rail.E_pa
    probes = Probes(bending_x_m=(2.4, 2.7))
    motion = Motion(18.0, 0.0, -8.0)
    stress = {m: e_pa * simulate(track, _one_axle_train(), motion, model=m, probes=probes,
                                 dt_s=5e-4).bending_strain for m in "abcd"}
    peak = np.abs(stress["a"]).max()
    assert 40e6 < peak < 80e6  # ~Q/(4 beta) / W_foot for a 110 kN wheel: ~54 MPa
    for m in "bcd":
        diff = np.abs(stress[m] - stress["a"]).max() / peak
        print(f"Fig. 11: model {m} vs a, max difference {100 * diff:.3f} % of peak")
        assert diff < 1e-2


def test_fig12_planar_vehicle_is_close_to_the_sum_of_delayed_forces(track):
    """Seed Figure 12: model (e) against superposed travelling forces (model a)."""
    probes = Probes(sleeper_x_m=(2.4,), bending_x_m=(2.4, 2.7))
    train = Train((shimmns((21.0e4, 22.0e4, 19.0e4, 20.5e4)),))  # unequal axles
    motion = Motion(18.0, 0.0, -12.0)
    re = simulate(track, train, motion, model="e", probes=probes, dt_s=5e-4)
    ra = simulate(track, train, motion, model="a", probes=probes, dt_s=5e-4)
    for name, e_sig, a_sig in (("bending", re.bending_strain, ra.bending_strain),
                               ("load cell", re.sleeper_force_n, ra.sleeper_force_n)):
        diff = np.abs(e_sig - a_sig).max() / np.abs(a_sig).max()
        print(f"Fig. 12: {name}, model e vs sum of delayed a: {100 * diff:.3f} % of peak")
        assert diff < 1e-2


class _Sine:
    """Rail profile r(x) = A sin(2 pi x / lambda)."""

    def __init__(self, amp_m, wavelength_m):
        self.amp_m, self.k = amp_m, 2 * np.pi / wavelength_m

    def r_m(self, x_m):
        return self.amp_m * np.sin(self.k * np.asarray(x_m))


def test_rigid_unsprung_mass_follows_the_profile(track):
    """Model (b): the wheel rides the profile, so P - Q = -m_w d2r/dt2 (rail deflection
    under the force variation is ~1 % of A): amplitude m_w A (2 pi v / lambda)^2."""
    amp, lam, v = 5e-3, 2.0, 20.0
    train = _one_axle_train()
    r = simulate(track, train, Motion(v, 0.0, -6.0), model="b", probes=CELLS,
                 profile=_Sine(amp, lam), t_end_s=0.5)
    m_w = train.vehicles[0].unsprung_mass_kg / 2
    expected = m_w * amp * (2 * np.pi * v / lam) ** 2
    x = r.wheel_x_m[0]
    on = (x > -3.0) & (x < 8.0)
    dp = r.contact_force_n[0, on] - r.static_wheel_load_n[0]
    # least-squares amplitude of the component in phase with sin(k x)
    basis = np.column_stack([np.sin(2 * np.pi * x[on] / lam), np.cos(2 * np.pi * x[on] / lam)])
    coef = np.linalg.lstsq(basis, dp, rcond=None)[0]
    print(f"model b on a sine: {np.hypot(*coef):.0f} N, closed form {expected:.0f} N")
    assert np.hypot(*coef) == pytest.approx(expected, rel=0.05)
    assert coef[0] > 0  # force peaks where the rail dips most steeply downward: r'' < 0


def test_slow_planar_vehicle_carries_its_static_loads(track):
    train = Train((shimmns((21.0e4, 22.0e4, 9.5e4, 17.0e4), left_share=0.55),))
    r = simulate(track, train, Motion(2.0, 0.0, -2.0), model="e", probes=CELLS,
                 side="right", t_end_s=3.0)
    np.testing.assert_allclose(r.static_wheel_load_n, train.static_wheel_loads_n("right"))
    dev = np.abs(r.contact_force_n - r.static_wheel_load_n[:, None]).max(axis=1)
    assert np.all(dev < 5e-3 * r.static_wheel_load_n)


@pytest.mark.parametrize("model", ["d", "e"])
def test_unilateral_contact_never_pulls_and_a_wheel_lifts(track, model):
    flats = (WheelFlat(0.09, 1.0), None, None, None)
    train = Train((shimmns("loaded", flats=flats),))
    r = simulate(track, train, Motion(25.0, 0.0, -6.0), model=model, probes=CELLS,
                 t_end_s=0.5)
    p = r.contact_force_n
    assert p.min() >= 0.0
    lifted = np.flatnonzero(p[0] == 0.0)
    assert lifted.size > 0
    print(f"model {model}: wheel 1 off the rail for {lifted.size} steps, peak {p.max():.0f} N")


def test_same_inputs_give_identical_outputs(track):
    train = Train((shimmns("loaded", flats=(None, WheelFlat(0.04, 2.0), None, None)),))
    kw = dict(model="e", probes=CELLS, profile=_Sine(1e-4, 3.0), t_end_s=0.4)
    r1 = simulate(track, train, Motion(20.0, 0.0, -4.0), **kw)
    r2 = simulate(track, train, Motion(20.0, 0.0, -4.0), **kw)
    assert np.array_equal(r1.sleeper_force_n, r2.sleeper_force_n)
    assert np.array_equal(r1.contact_force_n, r2.contact_force_n)


def test_braking_train_stops_and_direct_integration_matches_superposition(track):
    braking = Motion(10.0, -2.0, -20.0)
    t = np.linspace(0.0, 10.0, 1001)
    x = braking.front_m(t)
    assert np.all(np.diff(x) >= 0) and x[-1] == pytest.approx(-20.0 + 10.0**2 / 4.0)
    assert np.isnan(braking.time_at(x[-1] + 1.0))  # never reached
    train = Train((shimmns("loaded"),))
    # a vanishing acceleration takes the direct path; constant speed the superposition
    direct = simulate(track, train, Motion(20.0, 1e-12, -12.0), model="a", probes=CELLS,
                      t_end_s=1.9)
    sup = simulate(track, train, Motion(20.0, 0.0, -12.0), model="a", probes=CELLS,
                   t_end_s=1.9)
    diff = np.abs(direct.sleeper_force_n - sup.sleeper_force_n).max()
    assert diff < 1e-3 * sup.sleeper_force_n.max()
    stop = simulate(track, train, Motion(8.0, -4.0, -14.0), model="a", probes=CELLS)
    assert stop.wheel_x_m[0, -1] == pytest.approx(-14.0 - 1.62 + 8.0**2 / 8.0)


def test_vehicles_roll_on_and_off_the_model_without_a_step(track):
    """Wheels start 15 m before the model and leave past its end: the static continuation
    of the track beyond the ends keeps the wheel loads at their static values (a free rail
    end on rigid ground would give a 1-2 mm step and impacts of many times Q)."""
    train = paper8_train()
    start = track.x_start_m - 15.0
    r = simulate(track, train, Motion(20.0, 0.0, start), model="e", probes=CELLS)
    assert r.wheel_x_m[:, 0].max() < track.x_start_m
    assert r.wheel_x_m[:, -1].min() > track.x_end_m
    q = r.static_wheel_load_n[:, None]
    dev = np.abs(r.contact_force_n - q).max() / q.min()
    print(f"roll on/off: max wheel-load deviation {100 * dev:.2f} % of the lightest wheel")
    assert dev < 2e-2


def test_track_continuation_makes_the_ends_as_stiff_as_the_interior(track):
    """Static deflection under a load at, or 3 m beyond, the model's end with the
    continuation equals the interior deflection under the same load over a sleeper."""
    import scipy.sparse.linalg as spla

    from wim_model.contact import RailInterface

    rail = RailInterface(track)
    lu = spla.splu((track.K + rail.end_stiffness()).tocsc())

    def deflection(x_m):
        dofs, wts, g = rail.shape(np.array([x_m]))
        f = np.zeros(track.n_dof)
        np.add.at(f, dofs[0], wts[0])
        u = lu.solve(f)
        return float(wts[0] @ u[dofs[0]] + g[0])

    interior = deflection(2.4)
    free_end = track.static_solve([(track.x_start_m, 1.0)]).u[0]
    for x in (track.x_start_m, track.x_start_m - 3.0, track.x_end_m, track.x_end_m + 3.0):
        assert deflection(x) == pytest.approx(interior, rel=1e-2)
    assert free_end > 1.8 * interior  # what the continuation removes (a free end: ~2x)
