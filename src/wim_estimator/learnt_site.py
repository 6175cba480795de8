"""Weighing at a site that learns its track from its slow trains.

A site's sleepers do not change between trains; a slow train sees them with little
bounce. One passage's site fit (`SiteSensitivity`, the solver's ``site_fit``) takes
a load that varies while the axles cross the zone (a vehicle bouncing on its
suspension: a trend along the sleepers) for a pattern of sleeper stiffnesses, and its
posterior, which assumes constant loads, does not know it (on the field benchmark's
development sites, realistic cells, 15-20 m/s: even a 1 % prior around the stiffnesses
learnt from slow trains is pulled off by the passage's data and keeps most of the
error, where the learnt site held fixed does not); the dynamic part of the
wheel forces grows steeply with speed (the zone's mean force within 0.5-1.3 % of the
static load at 10 m/s, p95, 1.6-4 % at 15 m/s, on FRA class 6 and 5 rails:
docs/estimator.md, "Where the chain loses"). So (`site_solve`):

- a passage at most ``max_speed_mps`` fast is fitted with the site fit from what the
  earlier slow ones found (`SiteLearning.prior`) and, when sound (`learn_from`), hands
  its stiffnesses on; one that contradicts them (`SiteLearning.site_changed`: the
  track was worked on) is weighed again on its own data and the rail learns afresh;
- a faster one is weighed on the learnt site with no site fit of its own (the nominal
  basis corrected by the learnt stiffnesses, `learnt_basis`): it neither teaches the
  site nor tests it for a change;
- before the site's first slow train, a fast one gets its own site fit (``untaught``);
  with the dynamic error model its rail profile fit then fits the stiffnesses again
  together with the rail and the loads (`rail_profile.add_profile` with the
  sensitivity), which leaves the bounce to the profile rather than in the track.

The estimator (`wim_estimator.estimate.fit_passage`, the node and ``wim-estimate``)
and the field benchmark's ``best`` (`wim_estimator.bench.field`) both weigh this way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wim_estimator.basis import AxlePositions, Basis
from wim_estimator.results import ConfidenceLimits
from wim_estimator.sensitivity import SiteLearning, SiteSensitivity, SiteStiffness
from wim_estimator.solver import Solution, SolverOptions, solve

SITE_LEARN_MAX_SPEED_MPS = 10.0
"""Trains at most this fast (mean axle speed over the section, m/s) teach the site its
sleeper stiffnesses; faster ones are weighed on what they taught. On the field
benchmark's development sites the 10 m/s trains' bounce already biases the site a
little (the 5 m/s train's site alone does better), 15 m/s ones by several times more;
the value was not tuned."""

MAX_MODEL_ERROR = 0.05
"""A passage whose model leaves more than this fraction of the signal unexplained
(`Solution.model_error`) does not teach the site: it is not the site the data show but a
fault. Measured (model e, the field benchmark's sites 1000-1001 on FRA class 6 and 5
rails, both load-cell options, a train at each of 5, 10, 20, 30 m/s, the faults injected
into the same passages): sound trains leave 0.8-2.0 % (realistic cells; the seed's noise
hides it: 0) at 5-10 m/s, up to 5.4 % at 20 m/s and 8.9 % at 30 m/s (the bounce); a
train whose RFID offsets are 0.3 m off behind its fourth axle 10-17 %, 1 m off 25-51 %,
a counter's speed 5 % off 33-117 %, their chi^2/dof (``quality``) with the seed's cells
being 1.2-1.5, 2.5-4.5 and 3.9-15 (the old gate, 4, passed most). 5 % is about the
geometric middle of 2.0 and 10. A cell whose gain is off (0.8: 4.2-5.3 %, realistic) may
teach: it looks like its sleeper's support, for every train alike; one at half gain is
dropped by the solver's health test with realistic cells (then nothing is learnt), not
with the seed's (up to 4.6 %)."""

MAX_SPEED_REFINE = ConfidenceLimits().speed_refine_tol
"""A passage whose counter speed the solver had to correct by more than this (relative,
``speed_refined``) does not teach the site. Sound passages need at most 0.64 % (0.22 %
at 5-10 m/s); a counter 5-20 % off is corrected by 4.7-31 %, and with the axles that far
off the samples taken for quiet hold signal, so ``model_error`` can read 0."""


def learn_from(learning: SiteLearning, rail: str, sol: Solution,
               max_model_error: float = MAX_MODEL_ERROR) -> bool:
    """Hand a passage's fitted stiffnesses on when its fit is sound: every channel used,
    at most ``max_model_error`` of the signal unexplained and the counter's speed
    refined by at most `MAX_SPEED_REFINE` (a wild passage must not teach the site).
    True when it did."""
    if (sol.site is None or not sol.channel_used.all()
            or not sol.model_error <= max_model_error
            or not abs(sol.speed_scale - 1.0) <= MAX_SPEED_REFINE):
        return False
    learning.update(rail, sol.site)
    return True


def learnt_basis(basis: Basis, sens: SiteSensitivity, learnt: SiteStiffness) -> Basis:
    """``basis`` corrected by the learnt stiffnesses, as a known site (the solver fits no
    site and applies no conservation scale on it); its key is ``basis.key + ":learnt"``."""
    site = sens.corrected(basis, learnt.sleeper_x_m, learnt.delta)
    return site.with_values(site.values, f"{basis.key}:learnt")


@dataclass(frozen=True, eq=False)
class SiteSolve:
    """One passage weighed at a learning site.

    solution : the solve; basis : what its loads were fitted on (the learnt site's, or
    the nominal one); learnt : the passage taught the site; relearnt : it contradicted
    what was learnt (`SiteLearning.site_changed`), which was forgotten; untaught : it is
    faster than the slow trains and the site has learnt nothing yet, so it was weighed on
    its own site fit, which at speed takes part of the train's bounce for the site (the
    field bench's ``baseline``: errors of several %, beyond what the loads' standard
    errors or the dynamic table say).
    """

    solution: Solution
    basis: Basis
    learnt: bool = False
    relearnt: bool = False
    untaught: bool = False


def site_solve(y: np.ndarray, axles: AxlePositions | np.ndarray, speeds_mps: np.ndarray,
               basis: Basis, sens: SiteSensitivity, learning: SiteLearning, rail: str, *,
               speed_mps: float | None = None, options: SolverOptions | None = None,
               max_speed_mps: float = SITE_LEARN_MAX_SPEED_MPS,
               own_fit: Solution | None = None) -> SiteSolve:
    """``best``'s solve of one rail's passage at a site that learns its track from its
    slow trains (the module docstring).

    Parameters
    ----------
    y, axles, speeds_mps, basis, options : as `solve` (``basis`` nominal).
    sens : ``basis``'s `SiteSensitivity`.
    learning, rail : what the site learnt, updated in place; the rail's name in it.
    speed_mps : the passage's speed against ``max_speed_mps`` (m/s; default the mean of
        ``speeds_mps``).
    own_fit : the passage's own site fit (no prior) when the caller has it already
        (a slow passage with a prior needs it: the dispersion of `site_changed`).
    """
    opt = options or SolverOptions()

    def own() -> Solution:
        return own_fit if own_fit is not None else solve(y, axles, speeds_mps, basis, "best",
                                                         opt, sens)

    speed = float(np.mean(speeds_mps)) if speed_mps is None else float(speed_mps)
    prior = learning.prior(rail)
    if prior is not None and not prior.matches(
            basis.key, sens.sleepers_near(basis.channel_x_m, opt.site_margin_bays)):
        prior = None  # another layout's (the solver would ignore it too)
    if speed > max_speed_mps:
        if prior is None:
            return SiteSolve(own(), basis, untaught=True)
        site = learnt_basis(basis, sens, prior)
        return SiteSolve(solve(y, axles, speeds_mps, site, "best", opt), site)
    if prior is None:
        sol = own()
        return SiteSolve(sol, basis, learn_from(learning, rail, sol))
    sol = solve(y, axles, speeds_mps, basis, "best", opt, sens, prior)
    if sol.site is None:  # no site fit: nothing to test, nothing to teach
        return SiteSolve(sol, basis)
    alone = own()  # its quality is the dispersion: a wrong prior raises the prior fit's
    changed = learning.site_changed(prior, sol.site, alone.quality)
    if changed:  # the site is not the one learnt: weigh this train on its own data, relearn
        learning.forget(rail)
        sol = alone
    return SiteSolve(sol, basis, learn_from(learning, rail, sol), changed)
