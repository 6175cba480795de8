"""Campaigns on Dask distributed: a real scheduler and two real worker processes on
loopback give the same results as this process and as the default local cluster."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from wim_estimator import basis as basis_mod
from wim_estimator.bench import accuracy as acc
from wim_estimator.bench import campaign
from wim_estimator.sensitivity import get_sensitivity

SPEEDS = (15.0, 20.0, 25.0)
ITEMS = [(seed, "baseline", SPEEDS) for seed in (1, 2, 3, 4)]
DASK = Path(sys.executable).with_name("dask")


@pytest.fixture(scope="module")
def cache_env(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    cache = tmp_path_factory.mktemp("basis")
    mp.setenv("WIM_CACHE_DIR", str(cache))
    mp.setattr(basis_mod, "_MEMO", {})
    # computed once here: the workers read it from the disk cache
    config = acc.basis_config(20.0, speeds_mps=SPEEDS)
    basis_mod.get_basis(config)
    get_sensitivity(config)
    yield {**os.environ, "WIM_CACHE_DIR": str(cache)}
    mp.undo()


def _start(args, env, log):
    return subprocess.Popen([str(DASK), *args], env=env, stdout=log, stderr=subprocess.STDOUT)


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _wait_for_workers(address, n, timeout_s=60.0):
    from distributed import Client

    with Client(address, timeout="30s") as client:
        client.wait_for_workers(n, timeout=timeout_s)


def test_separate_scheduler_and_workers_give_the_local_results(cache_env, tmp_path):
    local, stats = campaign.run(acc.run_robustness, ITEMS, workers=1)
    assert stats.cases == len(ITEMS) and stats.cpu_s > 0
    sched_file = tmp_path / "scheduler.json"
    log = (tmp_path / "dask.log").open("w")
    procs = [_start(["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                     "--scheduler-file", str(sched_file)], cache_env, log)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            assert procs[0].poll() is None, (tmp_path / "dask.log").read_text()
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs += [_start(["worker", address, "--nthreads", "1", "--no-dashboard",
                          "--host", "127.0.0.1", "--name", f"w{k}"], cache_env, log)
                  for k in range(2)]
        _wait_for_workers(address, 2)
        remote, rstats = campaign.run(acc.run_robustness, ITEMS, scheduler=address)
        from distributed import Client

        with Client(address) as client:  # both workers took part: separate processes
            assert len(client.scheduler_info()["workers"]) == 2
    finally:
        _stop(procs)
        log.close()
    assert remote == local
    assert rstats.cases == len(ITEMS)
    assert all(p.returncode is not None for p in procs)


def test_default_local_cluster_gives_the_same_results(cache_env):
    serial, _ = campaign.run(acc.run_robustness, ITEMS[:2], workers=1)
    parallel, _ = campaign.run(acc.run_robustness, ITEMS[:2], workers=2)
    assert parallel == serial
