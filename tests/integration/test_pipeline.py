"""The whole chain over DDS, each node its own process on the test's own domain.

- paper-8 through sim -> conditioning -> estimator equals the offline path (the same
  blocks through the same cores, no DDS) to 1e-9 relative, and the alarms the
  train's truth calls for arrive;
- a day of traffic (50 trains, model a, as fast as possible): one report per train;
- SIGKILL and restart of the estimator between trains loses no later train.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import Listener, Processes, wait_until
from rclpy.parameter import Parameter

from wim_estimator import conditioning_node, estimator_node
from wim_estimator.alarms import AlarmLimits
from wim_estimator.conditioning import Conditioner, SectionOccupancy
from wim_estimator.dynamic import DynamicLearning
from wim_estimator.estimate import EstimatorConfig, estimate_passage
from wim_estimator.passage import PassageBuffer
from wim_estimator.sensitivity import SiteLearning
from wim_estimator.site_state import SiteState
from wim_msgs_py import convert, topics
from wim_msgs_py.records import PassageReport, TrainTruth
from wim_sim.io import write_run
from wim_sim.node import train_events
from wim_sim.run import run_scenario
from wim_sim.scenario import load_scenario
from wim_sim.traffic import TrafficSpec, plan_traffic

SIM = "wim_sim.node"
COND = "wim_estimator.conditioning_node"
EST = "wim_estimator.estimator_node"
SIM_TIME = ["-p", "use_sim_time:=true"]
# Relative tolerance of the truth-based alarm expectations: the estimator's per-train
# maximum axle error target (issue 3: p95 of the per-train maximum <= 2 %) plus 0.5 %.
AXLE_TOL = 0.025


def _defaults(params: tuple) -> dict:
    """A node's parameter values when nothing overrides them."""
    return {p.name: None if isinstance(p.default, Parameter.Type) else p.default for p in params}


def offline_reports(scenario: str, block_samples: int = 100, *, section_from: str = "counter"
                    ) -> list[PassageReport]:
    """The chain without DDS: the sim node's events, in its order, through the same cores
    with the nodes' default parameters (conditioning, section occupancy, passage buffer,
    estimate); ``section_from="levels"``: the tare decides from the block levels."""
    run = run_scenario(load_scenario(scenario))
    cond_p, est_p = _defaults(conditioning_node.PARAMS), _defaults(estimator_node.PARAMS)
    conditioner = Conditioner(run.site, conditioning_node.conditioning_config(cond_p, run.site))
    occupancy = SectionOccupancy(run.site, margin_s=cond_p["tare.margin_s"])
    buffer = PassageBuffer(run.site, **{k.split(".", 1)[1]: v for k, v in est_p.items()
                                        if k.startswith("passage.")})
    config = EstimatorConfig(mode=est_p["mode"], filter_spec=conditioner.filter_spec)
    passages = []
    for ev in train_events(run, block_samples):
        if ev.kind == "detection":
            occupancy.add(ev.record)
            buffer.add_detection(ev.record)
        elif ev.kind == "vehicle":
            buffer.add_vehicle_read(ev.record)
        elif ev.kind == "block":
            clear = (occupancy.clear(ev.record.stamp_ns, ev.record.end_ns)
                     if section_from == "counter" else None)
            buffer.add_block(conditioner.process(ev.record, section_clear=clear))
        passages += buffer.poll()
    passages += buffer.flush()
    learning = SiteLearning() if est_p["site_learning"] else None  # the node's, in order
    return [estimate_passage(p, run.site, config, learning) for p in passages]


def _listen(listener: Listener) -> None:
    for t in (topics.PASSAGES, topics.ALARMS, topics.TRUTH, topics.DIAGNOSTICS):
        listener.subscribe(t.name, t.msg_class(), t.qos_profile())


def _start_chain(procs: Processes, sim_params: list[str], listener: Listener, *,
                 cond_params: tuple[str, ...] = (), est_params: tuple[str, ...] = ()) -> None:
    """Conditioning and estimator first; the simulator once the listener hears the
    estimator's outputs (a report sent before that match would be lost)."""
    cond = [a for p in ("wait_for_subscribers:=1", *cond_params) for a in ("-p", p)]
    procs.start("cond", ["-m", COND, "--ros-args", *SIM_TIME, *cond])
    procs.start("est", ["-m", EST, "--ros-args", *SIM_TIME,
                        *[a for p in est_params for a in ("-p", p)]])
    listener.wait_for_publishers(topics.PASSAGES.name, 1)
    listener.wait_for_publishers(topics.ALARMS.name, 1)
    params = ["wait_for_subscribers.axle_counter:=2", "wait_for_subscribers.train_info:=1",
              "wait_for_subscribers.truth:=1", *sim_params]
    procs.start("sim", ["-m", SIM, "--ros-args", *[a for p in params for a in ("-p", p)]])


def _reports(listener: Listener) -> list[PassageReport]:
    return [convert.report_from_msg(m) for m in listener.got(topics.PASSAGES.name)]


def _truths(listener: Listener) -> list[TrainTruth]:
    return [convert.truth_from_msg(m) for m in listener.got(topics.TRUTH.name)]


def _train_of(report: PassageReport, truths: list[TrainTruth]) -> TrainTruth:
    (truth,) = [t for t in truths if report.start_ns <= t.stamp_ns < report.end_ns]
    return truth


def _expected_alarms(truth: TrainTruth, lim: AlarmLimits) -> tuple[set, set]:
    """(must fire, must not fire) (kind, subject) pairs from the truth's static loads.

    An alarm must fire (warn or error) when the true value is clearly at or above
    the warn threshold, and must not when it is clearly below; values within the
    estimator's tolerance of the threshold are not judged.
    """
    must, must_not = set(), set()

    def judge(key: tuple[str, str], value: float, limit: float, tol: float) -> None:
        threshold = lim.warn_fraction * limit
        if value >= threshold * (1 + tol):
            must.add(key)
        elif value < threshold * (1 - tol):
            must_not.add(key)

    for a in truth.axles:
        judge(("axle_overload", f"axle {a.index}"), a.load_n, lim.axle_load_n, AXLE_TOL)
    for v, vid in enumerate(truth.vehicle_ids):
        gross = sum(a.load_n for a in truth.axles if a.vehicle_index == v)
        judge(("wagon_overload", f"vehicle {vid}"), gross, lim.wagon_gross_n, AXLE_TOL)
    return must, must_not


def wim_estimate_reports(scenario: str, out_dir: Path, *args: str) -> list[dict]:
    """``wim-estimate --json`` (and ``args``) on the run written by the simulator core."""
    write_run(run_scenario(load_scenario(scenario)), out_dir)
    wim_estimate = Path(sys.executable).with_name("wim-estimate")  # the console script
    done = subprocess.run([str(wim_estimate), str(out_dir), "--json", *args],
                          capture_output=True, text=True, check=True, timeout=120)
    return json.loads(done.stdout)["passages"]


@pytest.mark.parametrize(("section_from", "dynamic"), [("counter", False), ("levels", False),
                                                      ("counter", True)])
def test_paper8_chain_matches_offline_and_raises_the_truths_alarms(procs, listener, tmp_path,
                                                                   section_from, dynamic):
    """counter (the node's default, and wim-estimate's rule): against the
    ``wim-estimate`` command on the same run; levels: against the same cores fed in
    the sim node's order; dynamic: the node's ``dynamic_k0`` against ``wim-estimate
    --dynamic-k0`` (static loads, error bars with the dynamic part)."""
    _listen(listener)
    # paper-8 runs at 20 m/s: the node learns the site from it with a limit above that
    # (its one passage, nothing learnt before, is weighed on its own site fit either way)
    state = tmp_path / "site-state.json"  # what the site learns, kept by the node
    dyn = ("dynamic_k0:=0.5", f"site_state_file:={state}") if dynamic else ()
    _start_chain(procs, ["scenario:=paper-8", "speedup:=20.0"], listener,
                 cond_params=(f"tare.section_from:={section_from}",),
                 est_params=("site_learn_max_speed_mps:=25.0", *dyn))
    if section_from == "counter":
        # (the node's speed limit too: a passage that teaches is not weighed as untaught)
        (expected,) = wim_estimate_reports("paper-8", tmp_path / "run", *(
            ("--dynamic-k0", "0.5", "--site-learn-max-speed", "25") if dynamic else ()))
    else:
        (expected,) = [dataclasses.asdict(r)
                       for r in offline_reports("paper-8", section_from="levels")]
    wait_until(lambda: _reports(listener), 120, "the paper-8 report")
    assert procs.wait("sim", 30) == 0
    (report,) = _reports(listener)
    (truth,) = _truths(listener)
    assert report.passage_id == expected["passage_id"]
    assert len(report.axles) == len(truth.axles) == 8
    for got, want in zip(report.axles, expected["axles"], strict=True):
        assert math.isclose(got.load_n, want["load_n"], rel_tol=1e-9), (got, want)
        assert math.isclose(got.std_n, want["std_n"], rel_tol=1e-9)
    assert math.isclose(report.train.load_n, expected["train"]["load_n"], rel_tol=1e-9)

    def site_status() -> list:  # the stiffnesses the estimator learnt, on /diagnostics
        return [s for m in listener.got(topics.DIAGNOSTICS.name)
                for s in convert.health_from_msg(m) if s.name.endswith("estimator/site_left")]

    wait_until(site_status, 10, "the learnt sleeper stiffnesses on /diagnostics")
    values = dict(site_status()[-1].values)
    assert values["passages"] == "1" and sum(k.startswith("kt_pct@x=") for k in values) == 14
    if dynamic:  # the stiffnesses and the site's roughness, for a restarted node
        kept = SiteState.load(state)
        assert kept.learning.rails["left"].passages == 1 and "left" in kept.dynamics
        assert kept.dynamics["left"].k != DynamicLearning(k0=0.5).k  # (learnt from it)

    wait_until(lambda: listener.got(topics.ALARMS.name), 10, "the alarms of the passage")
    got = {(a.kind, a.subject) for m in listener.got(topics.ALARMS.name)
           for a in convert.alarms_from_msg(m)}
    must, must_not = _expected_alarms(truth, AlarmLimits())
    assert must, "paper-8's 22 t axles against 22.5 t must warn"
    assert must <= got
    assert not (must_not & got)


def _day_params(n: int, seed: int) -> list[str]:
    # 20x: the readers keep up with margin on 2 shared cores (at 50x, under load from
    # other processes, the keep-last 100 histories overflowed: blocks lost).
    return [f"trains:={n}", f"seed:={seed}", "set:=['model=a']", "speedup:=20.0",
            "traffic.vehicles:=[1, 3]", "traffic.speed_mps:=[12.0, 25.0]"]


def test_a_day_of_traffic_gives_exactly_one_report_per_train(procs, listener):
    n, seed = 50, 11
    _listen(listener)
    _start_chain(procs, _day_params(n, seed), listener)
    wait_until(lambda: len(_reports(listener)) >= n, 180, f"{n} reports")
    time.sleep(1.0)  # a doubled report would come right after
    reports, truths = _reports(listener), _truths(listener)
    assert len(truths) == n
    assert [t.train_id for t in truths] == [p.train_id for p in plan_traffic(TrafficSpec(n, seed))]
    assert len(reports) == n
    assert len({r.passage_id for r in reports}) == n
    matched = [_train_of(r, truths).train_id for r in reports]
    assert sorted(matched) == sorted(t.train_id for t in truths)
    for r in reports:
        assert len(r.axles) == len(_train_of(r, truths).axles)
    # Nothing lost on the way: the only gaps in time are the n - 1 between trains. The
    # statuses that say so are those after the last report (on a loaded machine the
    # estimator's status may come seconds after its reports).
    wait_until(lambda: _latest(listener, "estimator", "passages_reported") == n, 30,
               "the estimator's status after its last report")
    time.sleep(1.5)  # and the conditioning's after its last block
    assert _latest(listener, "conditioning", "gaps") == n - 1
    assert _latest(listener, "estimator", "buffer.gaps") == n - 1


def _latest(listener: Listener, status_suffix: str, key: str) -> int:
    """The last value of ``key`` in the /diagnostics statuses whose name ends so (-1:
    none yet)."""
    values = [int(kv.value) for m in listener.got(topics.DIAGNOSTICS.name) for s in m.status
              if s.name.endswith(status_suffix) for kv in s.values if kv.key == key]
    return values[-1] if values else -1


def test_killing_and_restarting_the_estimator_loses_no_later_train(procs, listener):
    n = 6
    _listen(listener)
    # 60 s gaps kept at 20x: 3 s of wall time between trains for the restart.
    _start_chain(procs, [*_day_params(n, 5), "skip_gaps:=false",
                         "traffic.gap_s:=[60.0, 60.0]"], listener)
    wait_until(lambda: len(_reports(listener)) >= 1, 120, "the first report")
    procs.kill("est")
    killed_at = time.monotonic()
    procs.start("est2", ["-m", EST, "--ros-args", *SIM_TIME, "-p", "diagnostics_period_s:=0.2"])

    def ready() -> float | None:
        arrivals = listener.arrivals[topics.DIAGNOSTICS.name]
        for msg, at in zip(listener.got(topics.DIAGNOSTICS.name), arrivals, strict=False):
            if at > killed_at and any(kv.key == "basis_ready" and kv.value == "True"
                                      for s in msg.status for kv in s.values):
                return at
        return None

    wait_until(lambda: ready() is not None, 60, "the restarted estimator ready")
    assert procs.wait("sim", 60) == 0
    wait_until(lambda: len(_truths(listener)) == n, 5, "every train's truth")
    ready_at = ready()
    truth_arrivals = dict(zip([t.train_id for t in _truths(listener)],
                              listener.arrivals[topics.TRUTH.name], strict=True))
    later = {tid for tid, at in truth_arrivals.items() if at > ready_at}
    assert len(later) >= 2, f"the restart took too long to test anything: {truth_arrivals}"
    time.sleep(2.0)
    truths = _truths(listener)

    def train_of(r: PassageReport) -> str:
        # the train the estimator was restarted in the middle of is reported from what
        # it saw after the restart, a window its truth's stamp may precede (a busy
        # machine): the last train stamped before that window ended
        if r.reason == "estimator_restarted":
            return max((t for t in truths if t.stamp_ns < r.end_ns),
                       key=lambda t: t.stamp_ns).train_id
        return _train_of(r, truths).train_id

    # At least once: killed between publishing a report and rewriting its journal, the
    # estimator leaves the passage listed, and the restarted one reports it again under
    # the same passage_id, not weighed; a consumer keeps a passage's first report.
    first: dict[str, PassageReport] = {}
    for r in _reports(listener):
        if r.passage_id in first:
            assert r.reason == "estimator_restarted", f"{r.passage_id} reported twice: {r}"
        first.setdefault(r.passage_id, r)
    reported = [train_of(r) for r in first.values()]
    assert later <= set(reported)
    assert len(reported) == len(set(reported)), reported  # no train under two passage ids


def _children(pid: int) -> list[int]:
    """Pids whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_wim_pipeline_prints_the_table_and_ctrl_c_leaves_no_orphans(ros_env, tmp_path):
    params = tmp_path / "fast.yaml"
    params.write_text("/**/wim_sim:\n  ros__parameters:\n    set: ['model=a']\n")
    proc = subprocess.Popen(
        [sys.executable, "-m", "wim_estimator.pipeline", "paper-8", "--params", str(params)],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True)
    lines: list[str] = []

    def read() -> None:
        for line in proc.stdout:
            lines.append(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        wait_until(lambda: any(line.startswith("   7 ") for line in lines), 90,
                   "the per-axle table of a first train")
        nodes = _children(proc.pid)
        assert len(nodes) == 3, nodes
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal sends
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(5)
    reader.join(5)
    wait_until(lambda: not any(_alive(p) for p in nodes), 5, "every node process gone")
    text = "".join(lines)
    assert "passage sim-paper-8-" in text and "true t" in text
    assert "Traceback" not in text


def test_two_sites_in_two_namespaces_share_one_domain(ros_env):
    """Two whole chains (wim-pipeline --namespace), each with its own /clock, one domain."""
    runs = {ns: subprocess.Popen(
        [sys.executable, "-m", "wim_estimator.pipeline", "paper-8", "--once", "--json",
         "--namespace", ns, "--seed", str(seed), "--timeout", "120"],
        env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True) for ns, seed in (("/site_a", 1), ("/site_b", 2))}
    try:
        out = {ns: p.communicate(timeout=150) for ns, p in runs.items()}
    finally:
        for p in runs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
    for ns, (stdout, stderr) in out.items():
        assert runs[ns].returncode == 0, stderr
        (line,) = stdout.splitlines()
        assert json.loads(line)["schema"] == "wim/passage_report/3"
    loads = {ns: [a["load_n"] for a in json.loads(o[0])["axles"]] for ns, o in out.items()}
    assert loads["/site_a"] != loads["/site_b"]  # each site weighed its own train (seeds)


def test_recorded_bag_estimates_offline_exactly_as_the_live_chain(ros_env, tmp_path):
    """issue 5: ``wim-estimate BAG`` (no DDS) gives the live pipeline's loads on the bag
    that ``wim-pipeline --record`` wrote of that very run."""
    bag = tmp_path / "run-bag"
    live = subprocess.run(
        [sys.executable, "-m", "wim_estimator.pipeline", "paper-8", "--once", "--json",
         "--record", str(bag), "--timeout", "120"],
        env=ros_env, capture_output=True, text=True, timeout=180, check=True)
    (report,) = [json.loads(line) for line in live.stdout.splitlines()]
    offline = subprocess.run([sys.executable, "-m", "wim_estimator.cli", str(bag), "--json"],
                             env=ros_env, capture_output=True, text=True, timeout=120,
                             check=True)
    (again,) = json.loads(offline.stdout)["passages"]
    assert report["passage_id"] == again["passage_id"]
    for got, want in zip(report["axles"], again["axles"], strict=True):
        assert math.isclose(got["load_n"], want["load_n"], rel_tol=1e-9)
        assert math.isclose(got["std_n"], want["std_n"], rel_tol=1e-9)
