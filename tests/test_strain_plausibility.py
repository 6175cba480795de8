"""Bridges that read a train implausibly (wrong sign, wrong scale) make its wheels
``failed``, never "round": the flat of flat-1 must not vanish behind a wiring fault."""

from __future__ import annotations

import dataclasses

import pytest

from wim_estimator.cli import passages_of
from wim_estimator.conditioning import ConditioningConfig
from wim_estimator.estimate import EstimatorConfig, fit_or_not_weighed
from wim_estimator.passage import Passage
from wim_msgs_py.vocabulary import AlarmKind, ImpactStatus
from wim_sim.run import SimRun, run_scenario
from wim_sim.scenario import load_scenario


@pytest.fixture(scope="module")
def flat(tmp_path_factory) -> tuple[SimRun, Passage, EstimatorConfig]:
    run = run_scenario(load_scenario("flat-1"))
    (passage,) = passages_of(run, ConditioningConfig())
    config = EstimatorConfig(speeds_mps=(18.0, 20.0, 22.0),
                             cache_dir=tmp_path_factory.mktemp("cache"))
    return run, passage, config


def scaled(p: Passage, factor: float) -> Passage:
    """``p`` with every bridge's reading multiplied by ``factor``."""
    assert p.strain is not None
    return dataclasses.replace(p, strain=dataclasses.replace(p.strain,
                                                             data=p.strain.data * factor))


def flat_alarms(rep) -> list:
    return [a for a in rep.alarms if a.kind == AlarmKind.WHEEL_FLAT]


def test_bridges_read_right_find_the_flat(flat):
    run, p, config = flat
    rep = fit_or_not_weighed(p, run.site, config).report
    assert rep.impact_status == ImpactStatus.MEASURED
    assert [w.wheel_class for w in rep.wheels].count("flat") == 1 and flat_alarms(rep)


@pytest.mark.parametrize("factor", [-1.0, 0.5, 4.0])
def test_bridges_of_the_wrong_sign_or_scale_fail_the_wheels_not_the_loads(flat, factor):
    run, p, config = flat
    good = fit_or_not_weighed(p, run.site, config).report
    rep = fit_or_not_weighed(scaled(p, factor), run.site, config).report
    assert rep.impact_status == ImpactStatus.FAILED
    assert rep.wheels == () and not flat_alarms(rep)
    assert rep.status == "weighed" and rep.train.load_n == good.train.load_n
