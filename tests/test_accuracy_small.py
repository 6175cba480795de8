"""A few sites of the accuracy benchmark: the goals' robustness cases and the ideal twin.

Table 3 conditions (20 m/s, 20 Hz, noise 5 %, bias 0.2 %, perturbation 5-10 %),
`best` mode, 3 sites per case; the full statistics are `wim-bench accuracy`.
"""

import numpy as np
import pytest

from wim_estimator import basis as basis_mod
from wim_estimator.bench import accuracy as acc

SPEEDS = (15.0, 20.0, 25.0)
SITES = (1, 2, 3)


@pytest.fixture(autouse=True, scope="module")
def _cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("WIM_CACHE_DIR", str(tmp_path_factory.mktemp("basis")))
    mp.setattr(basis_mod, "_MEMO", {})
    yield
    mp.undo()


@pytest.mark.parametrize("case", acc.ROBUSTNESS)
def test_each_robustness_case_stays_below_3_pct(case):
    errs = [acc.run_robustness((seed, case, SPEEDS)) for seed in SITES]
    assert max(errs) < 3.0, errs


def test_speed_refinement_recovers_most_of_a_counter_error():
    """Without the kinematic refinement the 2 % speed error costs far more."""
    from wim_estimator.solver import SolverOptions, solve

    basis = basis_mod.get_basis(acc.basis_config(20.0, speeds_mps=SPEEDS))
    train = acc.paper8()
    sim = acc.simulate_passage(train, acc.Conditions(), 1, np.random.default_rng([1, 1]))
    ax, sp = acc.axle_positions(sim, train)
    ax_bad = ax.adjusted(0.0, 1.02, acc.HEADS_X_M["entry"])  # right at the head, 2 % fast
    plain = solve(sim.samples, ax_bad, 1.02 * sp, basis, "best",
                  SolverOptions(refine_kinematics=False))
    refined = solve(sim.samples, ax_bad, 1.02 * sp, basis, "best")
    e_plain = max(acc._errors(plain.loads_n, train)["axle"])
    e_ref = max(acc._errors(refined.loads_n, train)["axle"])
    assert e_ref < 0.5 * e_plain, (e_plain, e_ref)
    assert refined.speed_scale * 1.02 == pytest.approx(1.0, abs=0.003)


def test_ideal_twin_is_exact_in_both_modes():
    """Nominal track, infinite bandwidth, no noise: the basis is the truth (<= 0.05 %)."""
    acc_basis = acc.basis_config(None, speeds_mps=SPEEDS)
    basis_mod.get_basis(acc_basis)
    train = acc.paper8()
    sim = acc.simulate_passage(train, acc.IDEAL, 0, np.random.default_rng(0))
    ax, sp = acc.axle_positions(sim, train)
    from wim_estimator.solver import solve

    for mode in ("paper", "best"):
        sol = solve(sim.samples, ax, sp, basis_mod.get_basis(acc_basis), mode)
        assert max(acc._errors(sol.loads_n, train)["axle"]) < 0.05
