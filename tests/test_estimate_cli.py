"""`wim-estimate` and `estimate_passage` over a real `wim-sim run` directory (paper-8)."""

import dataclasses
import functools
import json
import math

import numpy as np
import pytest

from wim_estimator import cli, estimate
from wim_estimator.conditioning import ConditioningConfig
from wim_estimator.estimate import EstimatorConfig, dynamic_table
from wim_estimator.sensitivity import SiteLearning
from wim_estimator.site_state import SiteState
from wim_msgs_py.jsoncodec import reports_from_json
from wim_sim import cli as sim_cli
from wim_sim.io import read_run

SPEEDS = (15.0, 20.0, 25.0)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    assert sim_cli.main(["run", "paper-8", "--out", str(out), "--set", "model=a",
                         "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def fast_config(tmp_path_factory):
    return functools.partial(EstimatorConfig, speeds_mps=SPEEDS,
                             cache_dir=tmp_path_factory.mktemp("cache"))


@pytest.mark.parametrize("mode", ["paper", "best"])
def test_estimates_every_axle_of_the_run(run_dir, fast_config, mode):
    sim, reports = cli.run(run_dir, fast_config(mode=mode), ConditioningConfig())
    assert len(reports) == 1
    rep = reports[0]
    truth = {a.index: a.load_n for a in sim.truth.axles}
    assert len(rep.axles) == len(truth) == 8
    errs = [abs(a.load_n / truth[a.index] - 1) for a in rep.axles]
    assert max(errs) < 0.03, errs  # disturbed Table 3 conditions
    assert rep.mode == mode
    assert [v.vehicle_id for v in rep.vehicles] == list(sim.truth.vehicle_ids)
    assert rep.train.load_n == pytest.approx(sum(a.load_n for a in rep.axles))


def test_json_output(run_dir, fast_config, monkeypatch, capsys):
    monkeypatch.setattr(cli, "EstimatorConfig", fast_config)
    assert cli.main([str(run_dir), "--json"]) == 0
    text = capsys.readouterr().out
    doc = json.loads(text)
    assert doc["schema"] == "wim/passage_reports/1"
    (rep,) = doc["passages"]
    assert len(rep["axles"]) == 8 and rep["mode"] == "best"
    (record,) = reports_from_json(text)  # the documented schema, every report validated
    assert record.axles[0].load_n == rep["axles"][0]["load_n"]
    assert {"load_n", "std_n", "speed_mps", "stamp_ns", "flags"} <= set(rep["axles"][0])


def test_site_fit_and_its_opt_out(run_dir, fast_config, monkeypatch, capsys):
    """--no-site-fit reaches the solver: the train mass stays within its standard
    error of the truth either way, but the two estimates are not the same."""
    monkeypatch.setattr(cli, "EstimatorConfig", fast_config)
    trains = []
    for extra in ([], ["--no-site-fit"]):
        assert cli.main([str(run_dir), "--json", *extra]) == 0
        (rep,) = json.loads(capsys.readouterr().out)["passages"]
        trains.append((rep["train"]["load_n"], rep["train"]["std_n"]))
    truth = sum(a.load_n for a in read_run(run_dir).truth.axles)
    for load, std in trains:
        assert abs(load - truth) < 4.0 * std
    assert trains[0][0] != trains[1][0]


def test_site_state_is_learnt_and_kept_across_runs(run_dir, fast_config, monkeypatch,
                                                  capsys, tmp_path):
    """--site-state: the second invocation starts from what the first one learnt; the
    run's train (20 m/s) teaches the site only with --site-learn-max-speed above that."""
    monkeypatch.setattr(cli, "EstimatorConfig", fast_config)
    state = tmp_path / "site.json"
    assert cli.main([str(run_dir), "--json", "--site-state", str(state)]) == 0
    capsys.readouterr()
    assert SiteLearning.load(state).rails == {}  # too fast to teach by default (10 m/s)
    for passages in (1, 2):
        assert cli.main([str(run_dir), "--json", "--site-state", str(state),
                         "--site-learn-max-speed", "25"]) == 0
        capsys.readouterr()
        assert SiteLearning.load(state).rails["left"].passages == passages
    assert cli.main([str(run_dir), "--site-learn-max-speed", "nan"]) == 2
    assert "site_learn_max_speed_mps" in capsys.readouterr().err
    state.write_text("{broken")
    assert cli.main([str(run_dir), "--site-state", str(state)]) == 2
    assert "site.json" in capsys.readouterr().err


def test_table_output_has_truth_and_errors(run_dir, fast_config, monkeypatch, capsys):
    monkeypatch.setattr(cli, "EstimatorConfig", fast_config)
    assert cli.main([str(run_dir), "--mode", "paper"]) == 0
    out = capsys.readouterr().out
    assert "true t" in out and "vehicle wagon-1" in out and "train" in out


def test_missing_and_broken_input(tmp_path, run_dir, capsys):
    assert cli.main([str(tmp_path / "nope")]) == 2
    assert "bad input" in capsys.readouterr().err
    broken = tmp_path / "broken"
    broken.mkdir()
    for f in run_dir.iterdir():
        (broken / f.name).write_bytes(f.read_bytes())
    (broken / "site.json").write_text("{")
    assert cli.main([str(broken)]) == 2
    assert "broken" in capsys.readouterr().err
    bad_cal = tmp_path / "cal.json"
    bad_cal.write_text("[]")
    assert cli.main([str(run_dir), "--calibration", str(bad_cal)]) == 2


def test_the_run_reads_back(run_dir):
    assert read_run(run_dir).samples.shape[0] == 10


def test_make_and_use_a_site_calibration(run_dir, fast_config, monkeypatch, tmp_path, capsys):
    refs = []
    for k, v in enumerate((15.0, 25.0)):
        out = tmp_path / f"ref{k}"
        assert sim_cli.main(["run", "paper-8", "--out", str(out), "--set", "model=a",
                             "--set", f"motion.speed_mps={v}", "--seed", str(10 + k),
                             "--quiet"]) == 0
        refs.append(str(out))
    monkeypatch.setattr(cli, "EstimatorConfig", fast_config)
    cal = tmp_path / "site.cal.json"
    assert cli.main([*refs, "--make-calibration", str(cal)]) == 0
    assert cal.exists()
    capsys.readouterr()
    assert cli.main([str(run_dir), "--calibration", str(cal), "--json"]) == 0
    (rep,) = json.loads(capsys.readouterr().out)["passages"]
    assert rep["mode"] == "calibrated"


def test_static_loads_with_dynamic_errors_through_the_estimator(run_dir, fast_config):
    """dynamic_k0: the report's standard errors (axle, vehicle, train) hold the dynamic
    part on top of the noise's; a constant-force run stays weighed as before."""
    _, plain = cli.run(run_dir, fast_config(mode="best"), ConditioningConfig())
    sim, dyn = cli.run(run_dir, fast_config(mode="best", dynamic_k0=0.5),
                       ConditioningConfig())
    a, b = plain[0], dyn[0]
    truth = {x.index: x.load_n for x in sim.truth.axles}
    assert max(abs(x.load_n / truth[x.index] - 1) for x in b.axles) < 0.03
    table = dynamic_table()
    zone = table.zone(10)
    for x, y in zip(a.axles, b.axles, strict=True):
        mass_t = sum(v.load_n for v in b.vehicles if v.index == y.vehicle_index) / 9.81e3
        # the table knows the wagons (their modal energies teach the site's k: on constant
        # forces they are the noise's, so k falls from k0, and a dynamic part stays)
        assert table.kind(zone, "shimmns", mass_t) is not None
        assert y.std_n > x.std_n
    assert all(y.std_n > x.std_n for x, y in zip(a.vehicles, b.vehicles, strict=True))
    assert b.train.std_n > a.train.std_n
    with pytest.raises(Exception, match="dynamic_k0"):
        fast_config(dynamic_k0=float("nan"))


@pytest.fixture(scope="module")
def led_run_dir(tmp_path_factory):
    """paper-8's two wagons behind a Bo'Bo' (the reference load), model (e) on FRA class 5
    at 20 m/s, the seed's load cells."""
    out = tmp_path_factory.mktemp("led")
    train = ("train={preset: null, vehicles: [{type: loco_bobo}, "
             "{type: shimmns, axle_loads_t: [22, 22, 21, 21]}, "
             "{type: shimmns, axle_loads_t: [9.5, 13, 16.5, 17]}]}")
    assert sim_cli.main(["run", "paper-8", "--out", str(out), "--set", "model=e", "--set",
                         "irregularity={psd: fra-class-5}", "--set", train, "--quiet"]) == 0
    return out


def test_the_site_learns_its_rail_from_one_passage_to_the_next(led_run_dir, run_dir,
                                                               fast_config, capsys):
    """With dynamic_k0 the profile fit's evidence of the site's rail is kept from one
    passage to the next (`DynamicLearning.rail`), each passage weighed before its own
    is added; a train without a locomotive is not profile-fitted (the table's errors are
    of locomotive-led trains) and teaches nothing of the rail; and `wim-estimate
    --dynamic-k0` weighs that way (its error bars hold the dynamic part: wider than the
    plain run's)."""
    cfg = fast_config(mode="best", dynamic_k0=0.5)
    dynamics: dict = {}
    cli.run(run_dir, cfg, ConditioningConfig(), dynamics=dynamics)
    assert dynamics and all(d.rail is None for d in dynamics.values())
    _, first = cli.run(led_run_dir, cfg, ConditioningConfig(), dynamics=dynamics)
    assert all(d.rail is not None and d.rail.passages == 1 for d in dynamics.values())
    _, second = cli.run(led_run_dir, cfg, ConditioningConfig(), dynamics=dynamics)
    assert all(d.rail.passages == 2 for d in dynamics.values())
    # the same samples weighed again, now given the first's rail: another estimate
    assert [a.load_n for a in second[0].axles] != [a.load_n for a in first[0].axles]
    capsys.readouterr()
    args = [str(led_run_dir), "--json", "--quiet"]
    assert cli.main(args) == 0
    plain = json.loads(capsys.readouterr().out)["passages"][0]
    assert cli.main([*args, "--dynamic-k0", "0.5"]) == 0
    dyn = json.loads(capsys.readouterr().out)["passages"][0]
    assert dyn["train"]["std_n"] > plain["train"]["std_n"]


def test_what_the_site_learnt_of_its_dynamics_is_kept_across_runs(led_run_dir, fast_config,
                                                                  monkeypatch, capsys,
                                                                  tmp_path):
    """--site-state keeps the site's roughness and rail (`SiteState.dynamics`) beside its
    stiffnesses: a train weighed in a second invocation from the file is weighed as the
    second train of one invocation that weighs both, to the bit (a restarted estimator
    does not weigh its next fast train as a new site's first); a file's record that is
    not one is refused, naming its field. (Every train teaches the site here: a fast one
    before any slow one teaches it no rail.)"""
    monkeypatch.setattr(cli, "EstimatorConfig", fast_config)
    args = ["--json", "--quiet", "--dynamic-k0", "0.5", "--site-learn-max-speed", "inf"]
    assert cli.main([str(led_run_dir), str(led_run_dir), *args]) == 0
    both = json.loads(capsys.readouterr().out)["passages"]
    state = tmp_path / "site.json"
    alone = []
    for _ in range(2):
        assert cli.main([str(led_run_dir), *args, "--site-state", str(state)]) == 0
        alone += json.loads(capsys.readouterr().out)["passages"]
    assert alone == both
    kept = SiteState.load(state)
    assert kept.dynamics and all(d.rail.passages == 2 for d in kept.dynamics.values())
    stiff = SiteLearning.load(state).rails  # the stiffnesses alone
    assert stiff.keys() == kept.learning.rails.keys()
    for name, s in stiff.items():
        np.testing.assert_array_equal(s.delta, kept.learning.rails[name].delta)
        np.testing.assert_array_equal(s.cov, kept.learning.rails[name].cov)
    rail = sorted(kept.dynamics)[0]
    one = {"precision": [[1.0]], "shift": [1.0], "passages": 1.0}  # (another model's)
    for field, bad in (("n", -1.0), ("sum_e2", "nan"), ("rail", {"shift": [1.0]}),
                       ("rail", one), ("rail", {**one, "precision": [[1.0, 2.0], [0.0, 1.0]],
                                                "shift": [1.0, 1.0]})):
        doc = json.loads(state.read_text())
        doc["dynamics"][rail][field] = bad
        state.write_text(json.dumps(doc))
        assert cli.main([str(led_run_dir), "--site-state", str(state)]) == 2
        assert f"dynamics.{rail}" in capsys.readouterr().err
    state.write_text("[" * 100_000 + "]" * 100_000)
    assert cli.main([str(led_run_dir), "--site-state", str(state)]) == 2
    assert "site.json" in capsys.readouterr().err


def test_a_site_that_was_worked_on_forgets_its_rail(led_run_dir, fast_config, monkeypatch):
    """When the learnt sleepers are contradicted (`SiteSolve.relearnt`: the track was
    worked on), what the site knew of its rail is forgotten too (tamping leaves another
    profile): the rail then holds that passage's evidence alone. (Every train teaches the
    site here: a fast one before any slow one teaches it no rail.)"""
    cfg = fast_config(mode="best", dynamic_k0=0.5, site_learn_max_speed_mps=math.inf)
    dynamics: dict = {}
    learning = SiteLearning()
    for _ in range(2):
        cli.run(led_run_dir, cfg, ConditioningConfig(), learning, dynamics=dynamics)
    assert all(d.rail.passages == 2 for d in dynamics.values())
    real = estimate.site_solve
    monkeypatch.setattr(estimate, "site_solve",
                        lambda *a, **k: dataclasses.replace(real(*a, **k), relearnt=True))
    cli.run(led_run_dir, cfg, ConditioningConfig(), learning, dynamics=dynamics)
    assert all(d.rail.passages == 1 for d in dynamics.values())
