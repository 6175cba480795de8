"""`wim-estimate --plot` and the fit it draws: the fitted signal is the basis times the
reported loads (paper mode, recomputed here), the pictures are written per passage."""

import functools

import matplotlib.image as mpimg
import numpy as np
import pytest

from wim_estimator import cli
from wim_estimator.basis import RigidAxles, get_basis
from wim_estimator.conditioning import ConditioningConfig
from wim_estimator.estimate import EstimatorConfig, basis_config, fit_passage, rail_channels
from wim_estimator.passage import passage_kinematics
from wim_sim import cli as sim_cli
from wim_sim.io import read_run


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("plots")
    assert sim_cli.main(["run", "paper-8", "--out", str(tmp / "run"), "--set", "model=a",
                         "--quiet"]) == 0
    fast = functools.partial(EstimatorConfig, speeds_mps=(15.0, 20.0, 25.0),
                             cache_dir=tmp / "cache")
    return tmp, fast


def test_fitted_signal_is_the_basis_times_the_loads(setup):
    tmp, fast = setup
    cfg = fast(mode="paper")
    sim = read_run(tmp / "run")
    (passage,) = cli.passages_of(sim, ConditioningConfig())
    fit = fit_passage(passage, sim.site, cfg)
    (rail, idx), = rail_channels(sim.site).items()
    rf = fit.rails[rail]
    assert np.array_equal(rf.channels, idx)
    basis = get_basis(basis_config(sim.site, idx, cfg, rail), cache=cfg.cache_dir)
    kin = passage_kinematics(passage, sim.site)
    axles = RigidAxles(kin.x_ref_m(passage.t_s()), kin.offsets_m)
    model = basis.windows(axles, kin.axle_speeds_mps(kin.section_x_m)).combine(
        rf.solution.loads_n)
    fitted = rf.samples - rf.solution.residual
    assert np.abs(fitted - model).max() < 1e-6 * np.abs(model).max()
    # one rail: the axle load reported is twice the wheel load the basis carries
    assert fit.report.axles[0].load_n == pytest.approx(2 * rf.solution.loads_n[0], rel=1e-12)
    assert rf.t_s[0] == pytest.approx((passage.t0_ns - passage.start_ns) * 1e-9)


def test_plot_option_writes_both_pictures(setup, monkeypatch, capsys):
    tmp, fast = setup
    monkeypatch.setattr(cli, "EstimatorConfig", fast)
    assert cli.main([str(tmp / "run"), "--plot", str(tmp / "pics")]) == 0
    pics = sorted(p.name for p in (tmp / "pics").iterdir())
    assert len(pics) == 2 and pics[0].endswith("-loads.png") and pics[1].endswith(
        "-signals.png")
    for name in pics:
        img = mpimg.imread(tmp / "pics" / name)
        assert img.shape[0] > 300 and img.shape[1] > 500 and img.std() > 0.05
