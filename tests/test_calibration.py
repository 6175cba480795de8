"""Site calibration on a synthetic site whose true influence lines differ from the nominal ones.

Nominal and true tables are both closed-form quasi-static shapes passed through
the same sensor chain (`through_chain`), so the truth is known exactly.
"""

import numpy as np
import pytest

from wim_estimator.basis import Basis, BasisConfig, position_grid, through_chain
from wim_estimator.calibration import (
    ReferencePassage,
    SiteCalibration,
    calibrated_basis,
    fit_calibration,
)
from wim_estimator.errors import CalibrationError
from wim_estimator.solver import solve
from wim_model.track import track_preset
from wim_msgs_py.records import SensorDynamics

BETA, A_M = 1.36, 0.6
CH_X = np.arange(10) * 0.6
CONFIG = BasisConfig(
    track=track_preset("paper"), channel_x_m=tuple(CH_X), sample_rate_hz=1000.0,
    sensor=SensorDynamics(20.0, 0.7), speeds_mps=(10.0, 20.0, 30.0), dx_m=0.02,
)


def share(x, beta=BETA, gain=1.0):
    bx = beta * np.abs(x)
    return gain * A_M * beta / 2 * np.exp(-bx) * (np.cos(bx) + np.sin(bx))


def table(beta, gain):
    grid = position_grid(CONFIG)
    shapes = np.stack([share(grid, b, g) for b, g in zip(beta, gain, strict=True)])
    return Basis(CH_X, grid[0], CONFIG.dx_m, np.array(CONFIG.speeds_mps),
                 through_chain(shapes, CONFIG), key=CONFIG.key())


NOMINAL = table(np.full(10, BETA), np.ones(10))
rng0 = np.random.default_rng(42)
TRUE = table(BETA * (1 + rng0.uniform(-0.08, 0.08, 10)), 1 + rng0.uniform(-0.06, 0.06, 10))


def run(loads, offs, v, seed, noise=5e3):
    t = np.arange(0.0, (offs[-1] + 25.0) / v, 1e-3)
    ax = -10.0 + v * t[None, :] - offs[:, None]
    y = (TRUE.design(ax, np.full(len(loads), v))[0] @ loads).reshape(10, -1)
    y += np.random.default_rng(seed).uniform(-noise, noise, y.shape)
    return y, ax


REF_LOADS = np.array([20.0, 20.0, 20.0, 20.0, 6.0, 6.0, 6.0, 6.0]) * 9.80665e3 / 2
REF_OFFS = np.array([1.6, 3.4, 8.6, 10.4, 13.6, 15.4, 20.6, 22.4])
MEAS_LOADS = np.array([22.0, 22.0, 21.0, 21.0, 9.5, 13.0, 16.5, 17.0]) * 9.80665e3 / 2
MEAS_OFFS = np.array([1.62, 3.42, 8.62, 10.42, 13.66, 15.46, 20.66, 22.46])


@pytest.fixture(scope="module")
def calibration():
    refs = []
    for k, v in enumerate((10.0, 15.0, 20.0, 25.0, 30.0)):
        y, ax = run(REF_LOADS, REF_OFFS, v, seed=100 + k)
        refs.append(ReferencePassage(y, ax, np.full(8, v), REF_LOADS))
    return fit_calibration(refs, NOMINAL, CONFIG)


def test_corrected_basis_approaches_the_true_one(calibration):
    cal = calibrated_basis(NOMINAL, calibration, CONFIG)
    peak = TRUE.values.max()
    before = np.abs(NOMINAL.values - TRUE.values).max() / peak
    after = np.abs(cal.values - TRUE.values).max() / peak
    assert after < before / 2, (before, after)  # noise-limited (+-5 kN on 5 passages)
    assert np.all(calibration.rms_after < calibration.rms_before)


def test_calibration_reduces_load_errors_of_another_train(calibration):
    cal = calibrated_basis(NOMINAL, calibration, CONFIG)
    err_nom, err_cal = [], []
    for seed in range(6):
        y, ax = run(MEAS_LOADS, MEAS_OFFS, 20.0, seed=seed)
        v = np.full(8, 20.0)
        err_nom.append(np.abs(solve(y, ax, v, NOMINAL).loads_n / MEAS_LOADS - 1).max())
        err_cal.append(np.abs(solve(y, ax, v, cal).loads_n / MEAS_LOADS - 1).max())
    assert np.mean(err_cal) < 0.7 * np.mean(err_nom), (err_nom, err_cal)


def test_file_round_trip(calibration, tmp_path):
    path = tmp_path / "site.cal.json"
    calibration.save(path)
    back = SiteCalibration.load(path)
    assert back.basis_key == calibration.basis_key
    np.testing.assert_array_equal(back.coef, calibration.coef)
    np.testing.assert_array_equal(back.gain, calibration.gain)


def test_rejects_a_calibration_of_another_site(calibration, tmp_path):
    other = Basis(CH_X, NOMINAL.x0_m, NOMINAL.dx_m, NOMINAL.speed_mps, NOMINAL.values, "other")
    with pytest.raises(CalibrationError, match="basis_key"):
        calibrated_basis(other, calibration, CONFIG)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(CalibrationError, match="readable"):
        SiteCalibration.load(bad)
