"""The rail profile as the train's shared unknown (`wim_estimator.rail_profile`), on
signals built from the estimator's own influence lines with wheel forces driven by a
profile drawn from the model's prior: the model holds exactly, so the static loads must
come back, and the posterior must be calibrated (a Bayesian posterior under its own
prior: errors over standard errors of unit rms)."""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import quad

from wim_estimator import rail_profile
from wim_estimator.basis import RigidAxles
from wim_estimator.dynamic import StaticSolution
from wim_estimator.rail_profile import ProfileModel, RailEvidence, add_profile, profile_loads
from wim_estimator.solver import SolverOptions, solve
from wim_model.irregularity import psd_function
from wim_model.rough_rail import wheel_force_transfer
from wim_model.vehicles import (
    Train,
    locomotive_bobo,
    paper8_train,
    passenger_coach,
    sgns,
    shimmns,
)
from wim_msgs_py.errors import RecordError
from zone_basis import CH, RATE, tabulated

MODEL = ProfileModel(roughness=1.0)



@pytest.fixture(scope="module")
def basis(tmp_path_factory):
    yield from tabulated(tmp_path_factory)


def _rail(rng):
    """A profile drawn from `MODEL`'s prior: (n_k,) complex c, r(x) = Re[c e^{i Omega (x -
    x_e)}] = a cos + b sin."""
    sd = np.sqrt(MODEL.prior_var())
    n_k = MODEL.harmonics().size
    return sd[:n_k] * rng.standard_normal(n_k) - 1j * sd[n_k:] * rng.standard_normal(n_k)


def _passage(basis, train, v, rng, noise_n=20.0, c=None):
    """Samples of ``train`` at ``v`` on the profile ``c`` (`_rail`; None: drawn from
    ``rng``): each wheel's force is its static load plus the sum over the profile's
    harmonics of the vehicle's response (`wheel_force_transfer`) to the harmonic under
    every one of its wheels."""
    offs = train.axle_offsets_m
    q = train.static_wheel_loads_n("left")
    x0 = CH[0] - 4.0 - 0.5 * v
    n_s = int((CH[-1] + 4.0 + offs[-1] - x0) / v * RATE + 0.25 * RATE)
    t = np.arange(n_s) / RATE
    ax = RigidAxles(x0 + v * t, offs)
    om = MODEL.harmonics()
    c = _rail(rng) if c is None else c
    x_e = max(CH) + MODEL.lead_m
    force = np.repeat(q[:, None], n_s, axis=1)
    start = 0
    for veh in train.vehicles:
        n = veh.n_axles
        tr = wheel_force_transfer(veh, om * v, MODEL.track_k_n_per_m)
        for j in range(n):  # the profile under wheel j
            under = c[None, :] * np.exp(1j * np.outer(x0 + v * t - offs[start + j] - x_e, om))
            force[start:start + n] += np.real(under @ tr[:, :, j]).T
        start += n
    win = basis.windows(ax, np.full(offs.size, v))
    y = np.zeros((len(CH), n_s))
    for i in range(offs.size):
        y[:, win.k0[i]:win.k1[i]] += win.values[i] * force[i, win.k0[i]:win.k1[i]]
    y += rng.normal(0.0, noise_n, y.shape)
    return y, ax, np.full(offs.size, v), q, force


OPT = SolverOptions(site_fit=False, conservation_scale=False, refine_kinematics=False)
TRAIN = Train((shimmns("loaded", "a"), sgns("part", "b"), passenger_coach("c")))


def _errors(basis, model, draws=12):
    rng = np.random.default_rng(3)
    e_const, e_prof, z = [], [], []
    for _ in range(draws):
        y, ax, sp, q, _ = _passage(basis, TRAIN, 20.0, rng)
        sol = solve(y, ax, sp, basis, "best", OPT)
        fit = profile_loads(ax, sp, basis, sol, TRAIN.vehicles, TRAIN.vehicle_index, model)
        e_const.append(sol.loads_n / q - 1.0)
        e_prof.append(fit.loads_n / q - 1.0)
        z.append((fit.loads_n - q) / np.sqrt(np.diag(fit.cov)))
    return tuple(float(np.sqrt(np.mean(np.concatenate(a) ** 2))) for a in (e_const, e_prof, z))


def test_the_profile_fit_recovers_the_static_loads_and_its_posterior_is_calibrated(
        basis, monkeypatch):
    """With each vehicle's mass known (its suspension as simulated), the model holds
    exactly: the posterior mean takes out what the constant loads carry of the bounce, and
    the errors are as large as the posterior says."""
    monkeypatch.setattr(rail_profile, "scaled_vehicle", lambda veh, loads, by_axle=False: veh)
    const, prof, z = _errors(basis, MODEL, draws=30)  # one profile per draw: 30 samples
    print(f"masses known: axle error rms, constant loads {100 * const:.2f} %, profile fit "
          f"{100 * prof:.2f} %; z rms {z:.2f}")
    assert const > 0.01  # the dynamics show in the zone's mean forces ...
    assert prof < 0.15 * const  # ... and the profile takes them out
    assert 0.75 < z < 1.3  # a calibrated posterior (30 draws: the rms within ~25 %)


def test_the_masses_estimated_cost_a_little_and_later_passes_win_some_of_it_back(basis):
    """With each vehicle scaled to its estimated loads (the product's case: the constant
    loads are off by the bounce, and a loaded wagon's response near resonance moves by a
    fifth for 3 % of mass), the later passes, scaled to the previous profile fit's loads,
    come nearer the known-mass fit; the posterior, which takes the loads as known, is
    then too sure (the dynamic table carries that in the field). (From the constant
    loads alone: this train's vehicles are the catalogue's own, so the start at the types
    as catalogued would be the masses known.)"""
    start = replace(MODEL, mass_starts=("constant",))
    const, one, z_one = _errors(basis, replace(start, mass_passes=1))
    _, passes, z_passes = _errors(basis, start)
    print(f"masses estimated: axle error rms, constant loads {100 * const:.2f} %, profile "
          f"fit one pass {100 * one:.2f} % (z rms {z_one:.2f}), {MODEL.mass_passes} "
          f"{100 * passes:.2f} % (z rms {z_passes:.2f})")
    assert passes < 0.9 * one < 0.3 * const
    assert z_passes < z_one


def test_the_kinematics_taken_up_again_give_back_what_the_refinement_took_of_the_bounce(
        basis):
    """A long train of like wagons (a Bo'Bo' and 12 loaded Shimmns, the model exact) and a
    counter whose speed is 1 % high (positions scaled about the zone's middle, as the
    solver's refinement does): the wagons bounce alike on the one rail, and the solver's
    refinement on constant loads takes that alike part for kinematics too; the profile fit
    that fits the shift and speed scale again with the rail (`add_profile`) finds the
    counter's error, and weighs the vehicles nearer their static loads than the profile
    fit on the solver's kinematics."""
    train = Train((locomotive_bobo("l"), *(shimmns("loaded", f"w{i}") for i in range(12))))
    opt = SolverOptions(site_fit=False, conservation_scale=False)
    x_ref, high = float(np.mean(CH)), 1.01
    true_eps = 1.0 / high - 1.0
    rng = np.random.default_rng(4)
    eps_err, kept_err, took_err = [], [], []
    for _ in range(3):
        y, ax, sp, q, _ = _passage(basis, train, 20.0, rng)
        ax, sp = ax.adjusted(0.0, high, x_ref), sp * high
        sol = solve(y, ax, sp, basis, "best", opt)
        n_veh = len(train.vehicles)
        st = StaticSolution(sol.loads_n, sol.std_n, np.diag(sol.std_n**2), np.zeros(0),
                            np.zeros(n_veh, dtype=bool), np.full(n_veh, np.nan))
        kept = profile_loads(ax, sp, basis, sol, train.vehicles, train.vehicle_index, MODEL)
        _, took = add_profile(st, ax, sp, basis, sol, train.vehicles, train.vehicle_index,
                              MODEL)
        eps_err.append((sol.speed_scale - 1.0 - true_eps, took.extra[1] - true_eps))
        mass = np.bincount(train.vehicle_index, q)
        kept_err.append(np.bincount(train.vehicle_index, kept.loads_n) / mass - 1.0)
        took_err.append(np.bincount(train.vehicle_index, took.loads_n) / mass - 1.0)
    e = np.sqrt(np.mean(np.square(eps_err), axis=0))
    kept_rms, took_rms = (float(np.sqrt(np.mean(np.square(a)))) for a in (kept_err, took_err))
    print(f"speed scale error rms: refinement {100 * e[0]:.2f} %, taken up {100 * e[1]:.3f} "
          f"%; vehicle mass rms: on the refinement {100 * kept_rms:.2f} %, taken up "
          f"{100 * took_rms:.2f} %")
    assert e[1] < 0.2 * e[0]
    assert took_rms < 0.3 * kept_rms


def test_how_a_load_is_shared_between_axles_is_modelled(basis, monkeypatch):
    """paper-8's two wagons (axles 22, 22, 21, 21 t and 9.5, 13, 16.5, 17 t, the second's
    centre of gravity 0.69 m towards its rear bogie), known by type only (the catalogue's
    loaded Shimmns, as the product knows them), at 30 m/s on a class 5 rail: scaled to the
    profile fit's loads axle by axle, the fit weighs them nearly as well as with their
    true suspensions; scaled as a whole, centred, it does not converge there."""
    true = paper8_train()
    known = (shimmns("loaded"), shimmns("loaded"))
    scaled = rail_profile.scaled_vehicle

    def mass_error_rms(vehicles, by_axle: bool | None) -> float:
        """rms over 6 draws and both wagons of the fit's mass error (by_axle None: the
        vehicles as given, never scaled)."""
        monkeypatch.setattr(rail_profile, "scaled_vehicle", lambda veh, loads, later=False: (
            veh if by_axle is None else scaled(veh, loads, later and by_axle)))
        rng = np.random.default_rng(5)
        out = []
        for _ in range(6):
            y, ax, sp, q, _ = _passage(basis, true, 30.0, rng)
            sol = solve(y, ax, sp, basis, "best", OPT)
            fit = profile_loads(ax, sp, basis, sol, vehicles, true.vehicle_index, MODEL)
            out += [fit.loads_n[m].sum() / q[m].sum() - 1.0
                    for m in (true.vehicle_index == k for k in (0, 1))]
        return float(np.sqrt(np.mean(np.square(out))))

    truth = mass_error_rms(true.vehicles, None)
    centred, axles = mass_error_rms(known, False), mass_error_rms(known, True)
    print(f"paper-8's wagons' mass error rms at 30 m/s: true suspensions {100 * truth:.2f} %, "
          f"the type scaled as a whole {100 * centred:.2f} %, axle by axle {100 * axles:.2f} %")
    assert axles < 0.4 * centred
    assert axles < 3.0 * truth


def test_the_mass_passes_descend_and_do_not_stop_at_a_wrong_fixed_point(basis):
    """The fit's loads are a fixed point of the mass passes (the vehicles scaled to the
    loads they give), and there is more than one: paper-8's two wagons known by type only
    at 30 m/s on a class 5 rail, the third of these profiles has its constant loads
    +14 / +11 % off, and the bare iteration (each pass scaled to the last one's loads)
    settles at -8 / -17 %, of a misfit 100 x the descent's. Stepping only where the
    penalised misfit falls (`rail_profile.MASS_STEPS`), from each of the starts
    (`ProfileModel.mass_starts`), the fit of least misfit kept, the passes stay within
    2.5 % of the truth on every profile, each at a misfit no larger than the bare
    iteration's."""
    true = paper8_train()
    known = (shimmns("loaded"), shimmns("loaded"))
    rng = np.random.default_rng(3)
    worst = {}
    for _ in range(3):
        y, ax, sp, q, _ = _passage(basis, true, 30.0, rng)
        sol = solve(y, ax, sp, basis, "best", OPT)
        # the bare iteration: the first pass, then each a pass scaled to the last's loads
        bare = profile_loads(ax, sp, basis, sol, known, true.vehicle_index,
                             replace(MODEL, mass_passes=1))
        for _ in range(MODEL.mass_passes - 1):
            bare = bare.given(None)
        fits = {"bare": bare, "descent": profile_loads(ax, sp, basis, sol, known,
                                                       true.vehicle_index, MODEL)}
        # each start's descent alone: the fit returned is the one of least misfit
        alone = [profile_loads(ax, sp, basis, sol, known, true.vehicle_index,
                               replace(MODEL, mass_starts=(start,)))
                 for start in MODEL.mass_starts]
        least = min(alone, key=lambda f: f.objective)
        assert fits["descent"].objective == least.objective
        assert np.array_equal(fits["descent"].loads_n, least.loads_n)
        for name, fit in fits.items():
            err = max(abs(fit.loads_n[m].sum() / q[m].sum() - 1.0)
                      for m in (true.vehicle_index == k for k in (0, 1)))
            worst[name] = max(worst.get(name, 0.0), err)
        assert fits["descent"].objective <= fits["bare"].objective * (1.0 + 1e-9)
    print(f"paper-8's wagons, 3 profiles at 30 m/s: worst mass error, bare iteration "
          f"{100 * worst['bare']:.1f} %, descent {100 * worst['descent']:.2f} %")
    assert worst["bare"] > 0.15  # the wrong fixed point is there ...
    assert worst["descent"] < 0.025  # ... and the descent does not stop at it


def test_the_rail_evidence_is_the_likelihood_and_another_train_s_sharpens_the_fit(
        basis, monkeypatch):
    """`RailEvidence` is the harmonics' likelihood with the loads, offsets and drifts
    integrated out: the posterior mean of the harmonics is (prior precision + evidence)^-1
    shift (the Gaussian identity, computed here from the evidence alone against the fit's
    full inverse). And the rail is the site's: a train fitted with what another train
    over the same profile told of it (a different train, speed and noise) weighs closer
    to its static loads than alone."""
    monkeypatch.setattr(rail_profile, "scaled_vehicle", lambda veh, loads, by_axle=False: veh)
    model = replace(MODEL, mass_passes=1)
    other = Train((sgns("loaded", "d"), shimmns("empty", "e"), passenger_coach("f")))
    rng = np.random.default_rng(11)
    alone, helped = [], []
    for _ in range(8):
        c = _rail(rng)
        y, ax, sp, q, _ = _passage(basis, TRAIN, 20.0, rng, c=c)
        sol = solve(y, ax, sp, basis, "best", OPT)
        fit = profile_loads(ax, sp, basis, sol, TRAIN.vehicles, TRAIN.vehicle_index, model)
        ev = fit.evidence
        mean = np.linalg.solve(np.diag(1.0 / model.prior_var()) + ev.precision, ev.shift)
        # (two routes through systems of condition ~1e7 after scaling: agreement ~1e-5)
        assert mean == pytest.approx(fit.profile, abs=1e-3 * np.abs(fit.profile).max())
        y2, ax2, sp2, _, _ = _passage(basis, other, 28.0, rng, c=c)
        sol2 = solve(y2, ax2, sp2, basis, "best", OPT)
        seen = profile_loads(ax2, sp2, basis, sol2, other.vehicles, other.vehicle_index,
                             model).evidence
        with_rail = profile_loads(ax, sp, basis, sol, TRAIN.vehicles, TRAIN.vehicle_index,
                                  model, rail=seen)
        # the refit on the first fit's design is that fit (the masses known here)
        assert fit.given(seen).loads_n == pytest.approx(with_rail.loads_n, rel=1e-9)
        alone.append(fit.loads_n / q - 1.0)
        helped.append(with_rail.loads_n / q - 1.0)
    rms = [float(np.sqrt(np.mean(np.concatenate(e) ** 2))) for e in (alone, helped)]
    print(f"axle error rms: alone {100 * rms[0]:.3f} %, with another train's rail "
          f"{100 * rms[1]:.3f} %")
    assert rms[1] < 0.8 * rms[0]
    with pytest.raises(RecordError, match="rail"):
        profile_loads(ax, sp, basis, sol, TRAIN.vehicles, TRAIN.vehicle_index, model,
                      rail=RailEvidence(np.eye(2), np.zeros(2), 1))


def test_prior_variance_is_the_spectrum_over_the_band():
    """Sum of the harmonics' variances = the integral of the one-sided PSD over the band
    (the profile's variance), to the discretisation's accuracy: 1 % with the shipped
    256 m period, 0.2 % with 2048 m (the steep long-wavelength end sets the error)."""
    for period_m, rel in ((256.0, 0.02), (2048.0, 0.002)):
        m = ProfileModel(period_m=period_m)
        lo, hi = 2 * math.pi / m.band_m[1], 2 * math.pi / m.band_m[0]
        exact = quad(psd_function(m.psd), lo, hi, limit=400)[0] * m.roughness**2
        got = float(np.sum(m.prior_var()[:m.harmonics().size]))
        assert got == pytest.approx(exact, rel=rel), period_m
        assert m.harmonics().min() >= lo - 1e-12 and m.harmonics().max() <= hi + 1e-12


@pytest.mark.parametrize(("field", "value"), [("roughness", -1.0), ("period_m", 50.0),
                                              ("band_m", (3.0, 2.0)), ("decimate", 0),
                                              ("track_k_n_per_m", math.nan)])
def test_bad_models_name_the_field(field, value):
    with pytest.raises(RecordError, match=field):
        replace(ProfileModel(), **{field: value}).validate()


def test_slow_trains_and_solutions_without_residual_keep_the_static_solution(basis):
    y, ax, sp, q, _ = _passage(basis, TRAIN, 20.0, np.random.default_rng(5))
    sol = solve(y, ax, sp, basis, "best", OPT)
    st = StaticSolution(sol.loads_n, sol.std_n, np.diag(sol.std_n**2), np.zeros(0),
                        np.zeros(3, dtype=bool), np.full(3, np.nan))
    assert add_profile(st, ax, sp, basis, sol, TRAIN.vehicles, TRAIN.vehicle_index,
                       min_speed_mps=25.0) == (st, None)
    assert add_profile(st, ax, sp, basis, replace(sol, residual=np.zeros((0, 0))),
                       TRAIN.vehicles, TRAIN.vehicle_index) == (st, None)
    got, fit = add_profile(st, ax, sp, basis, sol, TRAIN.vehicles, TRAIN.vehicle_index)
    assert got.profile_loads_n is not None and got.profile_loads_n.shape == q.shape
    assert fit is not None and fit.evidence.passages == 1


def test_the_design_built_in_chunks_is_the_same_fit(basis, monkeypatch):
    """The normal equations accumulated over chunks of rows (memory bounded for a long
    train) equal those of one chunk, and a vehicle the catalogue does not know keeps
    constant forces in the fit and is not called profile-fitted."""
    y, ax, sp, _, _ = _passage(basis, TRAIN, 20.0, np.random.default_rng(8))
    sol = solve(y, ax, sp, basis, "best", OPT)
    whole = profile_loads(ax, sp, basis, sol, TRAIN.vehicles, TRAIN.vehicle_index, MODEL)
    monkeypatch.setattr(rail_profile, "CHUNK_ROWS", 7)
    chunked = profile_loads(ax, sp, basis, sol, TRAIN.vehicles, TRAIN.vehicle_index, MODEL)
    np.testing.assert_allclose(chunked.loads_n, whole.loads_n, rtol=1e-7)  # to rounding
    np.testing.assert_allclose(chunked.cov, whole.cov, rtol=1e-6)
    assert whole.fitted.tolist() == [True, True, True]
    unknown = profile_loads(ax, sp, basis, sol, (TRAIN.vehicles[0], None, TRAIN.vehicles[2]),
                            TRAIN.vehicle_index, MODEL)
    assert unknown.fitted.tolist() == [True, False, True]


def test_phases_made_per_chunk_are_the_kept_ones(basis, monkeypatch):
    """Beyond `PHASE_CACHE_BYTES` (a long train) the harmonics' block means are made again
    for every chunk from the axles' samples, not kept: the same sums over the same
    samples, so the same fit to the last bit, with chunks that cut axles' rows anywhere
    (chunks of 7 rows of 3 samples, against an axle's ~1000 samples)."""
    y, ax, sp, _, _ = _passage(basis, TRAIN, 20.0, np.random.default_rng(9))
    sol = solve(y, ax, sp, basis, "best", OPT)
    monkeypatch.setattr(rail_profile, "CHUNK_ROWS", 7)
    model = replace(MODEL, decimate=3)
    kept = profile_loads(ax, sp, basis, sol, TRAIN.vehicles, TRAIN.vehicle_index, model)
    assert rail_profile._System.build(ax, sp, basis, sol, model).phases is not None
    monkeypatch.setattr(rail_profile, "PHASE_CACHE_BYTES", 0.0)
    assert rail_profile._System.build(ax, sp, basis, sol, model).phases is None
    made = profile_loads(ax, sp, basis, sol, TRAIN.vehicles, TRAIN.vehicle_index, model)
    np.testing.assert_array_equal(made.loads_n, kept.loads_n)
    np.testing.assert_array_equal(made.cov, kept.cov)


def test_phase_means_are_the_block_means_of_each_harmonic_s_exponential():
    """`_phase_means` (the phases as powers of one step's, each row a matrix product)
    against the plain definition: e^{i om_k dx} made for each harmonic, times the values,
    the window placed at its first sample in a zero row of whole blocks, averaged block by
    block, for any rows lo..hi of the window (126 harmonics: to 1e-13)."""
    rng = np.random.default_rng(1)
    om = MODEL.harmonics()
    for _ in range(200):
        dec, n_t = int(rng.integers(1, 13)), int(rng.integers(1, 300))
        k0 = int(rng.integers(0, 50))
        dx = np.cumsum(rng.uniform(0.01, 0.05, n_t)) - float(rng.uniform(0, 20))
        values = rng.standard_normal((3, n_t))
        r0, r1 = k0 // dec, -(-(k0 + n_t) // dec)
        lo = int(rng.integers(r0, r1))
        hi = int(rng.integers(lo + 1, r1 + 1))
        full = np.zeros((om.size, 3, r1 * dec), dtype=complex)
        full[:, :, k0:k0 + n_t] = np.exp(1j * om[:, None, None] * dx) * values
        means = full.reshape(om.size, 3, r1, dec).mean(axis=-1)[:, :, lo:hi]
        got = rail_profile._phase_means(om, dx, values, k0, dec, lo, hi)
        np.testing.assert_allclose(got, means, rtol=0, atol=1e-13)


def test_block_means_are_the_padded_windows_means():
    """`_block_mean` (sums by `np.add.reduceat`) against the plain definition: the window
    placed at its first sample in a zero row of whole blocks, averaged block by block."""
    rng = np.random.default_rng(0)
    for _ in range(500):
        dec, n_s = int(rng.integers(1, 13)), int(rng.integers(1, 200))
        n_rows = -(-n_s // dec)
        k0 = int(rng.integers(0, n_s))
        a = rng.standard_normal((2, int(rng.integers(1, n_s - k0 + 1))))
        full = np.zeros((2, n_rows * dec))
        full[:, k0:k0 + a.shape[1]] = a
        means = full.reshape(2, n_rows, dec).mean(axis=-1)
        r0, got = rail_profile._block_mean(a, k0, dec, n_rows)
        np.testing.assert_allclose(got, means[:, r0:r0 + got.shape[1]], atol=1e-12)
        assert r0 == k0 // dec and r0 + got.shape[1] == -(-(k0 + a.shape[1]) // dec)
