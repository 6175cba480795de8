"""The frequency-domain wheel forces of `wim_model.rough_rail` against the time-domain
coupled simulation (`simulate`, model e on the paper track, 1 ms steps): two independent
computations of one vehicle's forces on one rail profile."""

import math

import numpy as np
import pytest

from wim_model.irregularity import random_profile
from wim_model.rough_rail import point_stiffness_n_per_m, wheel_force_transfer
from wim_model.simulate import Motion, Probes, simulate
from wim_model.track import build_track, track_preset
from wim_model.vehicles import Train, locomotive_coco, passenger_coach, sgns, shimmns


def _harmonics(profile, dx_m=0.05):
    """The periodic profile's harmonics: (Omega (rad/m), complex c) with r(x) = sum Re[c
    e^{i Omega (x - x0)}], from its samples on a grid over one period (exact for the
    generator's grid)."""
    n = round(profile.period_m / dx_m)
    x = profile.x0_m + dx_m * np.arange(n)
    spec = np.fft.rfft(profile.r_m(x)) / n
    c = 2.0 * spec
    c[0] /= 2.0
    om = 2.0 * math.pi * np.arange(spec.size) / profile.period_m
    keep = np.abs(c) > 1e-9 * np.abs(c).max()
    return om[keep], c[keep]


def test_point_stiffness_is_the_winkler_value():
    """Qβ/2k of the paper track over a sleeper: 100 kN deflect it 0.816 mm (README)."""
    k = point_stiffness_n_per_m(track_preset("paper"))
    assert 100e3 / k == pytest.approx(0.816e-3, rel=0.02)


def test_static_limits_follow_the_suspension_statics():
    """omega -> 0: a vehicle on 2-axle bogies is statically determinate (each bogie and
    the body on two springs), so no profile changes its loads, and the dynamic forces
    grow as omega^2 (inertia); a 3-axle bogie is not: a dip under its middle wheel
    unloads that wheel even quasi-statically."""
    k_t = 1.2e8
    wagon = wheel_force_transfer(shimmns("loaded"), np.array([0.0, 0.01, 0.02]), k_t)
    assert np.abs(wagon[0]).max() < 1e-6 * k_t
    assert np.abs(wagon[2]).max() / np.abs(wagon[1]).max() == pytest.approx(4.0, rel=0.01)
    coco = wheel_force_transfer(locomotive_coco(), np.array([0.0]), k_t)[0].real
    assert np.allclose(coco.sum(axis=1), 0.0, atol=1e-6 * k_t)  # a uniform lift: nothing
    assert coco[1, 1] < -0.1 * locomotive_coco().primary_k_n_per_m


@pytest.mark.parametrize(("veh", "speed_mps"), [(shimmns("loaded"), 20.0),
                                               (sgns("part"), 30.0),
                                               (passenger_coach(), 10.0)])
def test_forces_on_a_rough_rail_match_the_coupled_simulation(veh, speed_mps):
    track = build_track(track_preset("paper"))
    profile = random_profile(-260.0, 40.0, seed=7, psd="fra-class-5")
    lead_s = 6.0  # > 3 decays of the slowest body mode: the start has died out
    train = Train((veh,))
    x0 = track.x_start_m - lead_s * speed_mps
    resp = simulate(track, train, Motion(speed_mps=speed_mps, x_front0_m=x0), model="e",
                    probes=Probes(sleeper_x_m=(0.0,)), profile=profile, dt_s=1e-3)
    om, c = _harmonics(profile)
    t = wheel_force_transfer(veh, om * speed_mps, point_stiffness_n_per_m(track_preset("paper")))
    xw = resp.wheel_x_m  # (n_w, n_s)
    last = resp.t_s >= lead_s - 1.0  # the steady part, on the model and before it
    predicted = np.zeros((veh.n_axles, int(last.sum())))
    for j in range(veh.n_axles):
        phase = np.exp(1j * np.outer(xw[j, last] - profile.x0_m, om)) * c[None, :]
        predicted += np.real(phase @ t[:, :, j]).T
    dynamic = resp.contact_force_n[:, last] - train.static_wheel_loads_n("left")[:, None]
    for i in range(veh.n_axles):
        corr = np.corrcoef(predicted[i], dynamic[i])[0, 1]
        ratio = np.std(predicted[i]) / np.std(dynamic[i])
        print(f"{veh.vehicle_type} {speed_mps} m/s wheel {i}: corr {corr:.4f}, std ratio "
              f"{ratio:.4f}, dynamic rms {np.std(dynamic[i]):.0f} N")
        assert corr > 0.998
        assert ratio == pytest.approx(1.0, abs=0.02)
