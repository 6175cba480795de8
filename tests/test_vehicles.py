"""Vehicles: the catalogue's data, exact static wheel loads of the planar model, flats."""

import dataclasses
import math

import numpy as np
import pytest

from wim_model.dynamics import vehicle_system
from wim_model.vehicles import (
    G_MPS2,
    Train,
    WheelFlat,
    paper8_train,
    passenger_coach,
    shimmns,
)
from wim_msgs_py.errors import RecordError


def _static_contact_forces(train, model, side, rng):
    """Contact forces (f - K q) at the wheel DOFs in static equilibrium, wheels held at
    random heights: a statically determinate vehicle gives the same forces for any."""
    vs = vehicle_system(train, model, side)
    q = vs.static_state(rng.normal(0.0, 1e-3, vs.wheel_dof.size))
    return (vs.f_n - vs.K @ q)[vs.wheel_dof]


def test_paper8_is_the_benchmark_of_the_domain_notes():
    train = paper8_train()
    expected_x = np.array([1.62, 3.42, 8.62, 10.42])
    np.testing.assert_allclose(train.axle_offsets_m, np.concatenate([expected_x,
                                                                     expected_x + 12.04]))
    loads_t = [22.0, 22.0, 21.0, 21.0, 9.5, 13.0, 16.5, 17.0]
    np.testing.assert_allclose(train.static_axle_loads_n, np.array(loads_t) * 1000 * 9.80665)
    assert train.vehicle_index.tolist() == [0] * 4 + [1] * 4
    assert train.bogie_index.tolist() == [0, 0, 1, 1, 2, 2, 3, 3]
    assert train.length_m == pytest.approx(24.08)


@pytest.mark.parametrize("side", ["left", "right"])
def test_planar_model_reproduces_unequal_static_wheel_loads_exactly(side):
    rng = np.random.default_rng(3)
    # off-centre loads: unequal axles within each bogie and unequal rails
    wagon = shimmns((9.5e4, 13.0e4, 16.5e4, 17.0e4), vehicle_id="a",
                    left_share=(0.45, 0.5, 0.55, 0.6))
    train = Train((paper8_train().vehicles[0], wagon, passenger_coach("c")))
    expected = train.static_wheel_loads_n(side)
    for model in ("b", "c", "d", "e"):
        got = _static_contact_forces(train, model, side, rng)
        np.testing.assert_allclose(got, expected, rtol=1e-9, err_msg=model)


def test_planar_model_masses_add_up_to_the_rail_share_of_the_vehicle():
    train = paper8_train()
    vs = vehicle_system(train, "e", "left")
    # translational masses: body, 2 bogies, 4 wheels per vehicle (pitch DOFs excluded)
    trans = np.concatenate([[0, 2, 4, 6, 7, 8, 9], 10 + np.array([0, 2, 4, 6, 7, 8, 9])])
    total = np.diag(vs.M)[trans].sum() * G_MPS2
    assert total == pytest.approx(train.static_wheel_loads_n("left").sum(), rel=1e-12)


def test_shimmns_load_states_and_catalogue_geometry():
    empty, loaded = shimmns("empty"), shimmns("loaded")
    assert empty.mass_kg == pytest.approx(22_500.0)
    assert loaded.mass_kg == pytest.approx(90_000.0)
    assert np.diff(loaded.bogie_centre_offsets_m)[0] == pytest.approx(7.00)
    for veh in (loaded, passenger_coach()):
        o = np.asarray(veh.axle_offsets_m)
        c = np.asarray(veh.bogie_centre_offsets_m)
        np.testing.assert_allclose(o[1] - o[0], veh.bogie_wheelbase_m)
        np.testing.assert_allclose((o[0] + o[1]) / 2, c[0])
        np.testing.assert_allclose((o[2] + o[3]) / 2, c[1])
        assert veh.body_mass_kg > 0


def test_flat_geometry():
    r = 0.46
    flat = WheelFlat(0.05, angle_rad=0.7)
    assert flat.depth_m(r) == pytest.approx(0.05**2 / (16 * r))
    circ = 2 * math.pi * r
    centre = r * 0.7
    s = np.linspace(-0.2, 0.2, 4001)
    drop = flat.drop_m(centre + s, r)
    assert drop.max() == pytest.approx(flat.depth_m(r), rel=1e-6)
    assert np.all(drop[np.abs(s) >= 0.025] == 0)
    # continuous at the edges, repeats every revolution
    assert flat.drop_m(centre + 0.025 - 1e-9, r) < 1e-12
    np.testing.assert_allclose(flat.drop_m(centre + s + 3 * circ, r), drop, atol=1e-15)


def test_bad_input_names_the_field():
    with pytest.raises(RecordError, match=r"left_share\.1"):
        shimmns("loaded", left_share=(0.5, 1.5, 0.5, 0.5))
    with pytest.raises(RecordError, match=r"shimmns\.load"):
        shimmns("half")
    with pytest.raises(RecordError, match=r"axle_loads_n\.2"):
        dataclasses.replace(shimmns(), axle_loads_n=(1e5, 1e5, -1.0, 1e5))
    with pytest.raises(RecordError, match=r"flat\.side"):
        WheelFlat(0.05, side="middle")
    with pytest.raises(RecordError, match=r"train\.vehicles"):
        Train((shimmns(vehicle_id="x"), shimmns(vehicle_id="x")))


def test_locomotives_3_axle_bogies_start_and_stay_in_static_equilibrium():
    """Model e with Bo'Bo' and Co'Co' bogies on a smooth rail: the contact forces are the
    static loads at the start, and each bogie's load (statically determinate) stays
    within 1 % while the vehicle rolls on and off the modelled track, as a Shimmns' does
    (0.6 %). Within a 3-axle bogie (indeterminate) the axles share it by the rail's
    local stiffness: ~2 % back and forth where the model meets its continuation."""
    from wim_model import Motion, Probes, build_track, simulate, track_preset
    from wim_model.vehicles import Train, locomotive_bobo, locomotive_coco

    track = build_track(track_preset("paper"))
    for loco in (locomotive_bobo(), locomotive_coco()):
        train = Train((loco,))
        resp = simulate(track, train, Motion(speed_mps=20.0, x_front0_m=-12.0), model="e",
                        probes=Probes(sleeper_x_m=(2.4,)))
        q = train.static_wheel_loads_n("left")[:, None]
        np.testing.assert_allclose(resp.contact_force_n[:, 0:1], q, rtol=1e-9)
        bogie = loco.bogie_of_axle()
        for b in (0, 1):
            p_b = resp.contact_force_n[bogie == b].sum(axis=0)
            assert np.max(np.abs(p_b / q[bogie == b].sum() - 1.0)) < 0.01
        assert loco.mass_kg == pytest.approx(86_000.0 if loco.n_axles == 4 else 126_000.0)


def test_a_3_axle_bogie_needs_affine_static_loads():
    from dataclasses import replace

    from wim_model.dynamics import vehicle_system
    from wim_model.vehicles import Train, locomotive_coco

    loco = locomotive_coco()
    q = list(loco.axle_loads_n)
    q[1] *= 1.1  # the middle axle heavier: no level-rail equilibrium of a rigid frame
    with pytest.raises(RecordError, match="affine"):
        vehicle_system(Train((replace(loco, axle_loads_n=tuple(q)),)), "e", "left")
