"""Shared harness for the tests over DDS: real rclpy + Fast DDS processes, no mocks.

Isolation: every test gets its own ``ROS_DOMAIN_ID`` (derived from the pid of the
pytest run and a per-test counter), UDPv4 only (no shared-memory segments left in
/dev/shm when a process is SIGKILLed), discovery restricted to localhost, ROS logs
in the test's tmp directory. Every process a test starts runs in its own process
group and is stopped at teardown whatever happens: SIGINT, wait, then SIGKILL of
the group.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from wim_estimator.pipeline import quiet_domain_id
from wim_msgs_py.nodes import BackgroundNode

PYTHON = sys.executable
_DOMAINS = itertools.count()
_DDS_ENV = {
    "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4",
    "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
}


def fresh_domain_id() -> int:
    """A domain id nobody else is using now (another session may run its tests too)."""
    return quiet_domain_id(os.getpid() * 1000 + next(_DOMAINS))


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``predicate`` every 20 ms; fail the test naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.02)


class Processes:
    """Node processes of one test, each in its own process group, logs in ``log_dir``."""

    def __init__(self, env: dict[str, str], log_dir: Path) -> None:
        self.env = env
        self.log_dir = log_dir
        self._procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, argv: list[str]) -> subprocess.Popen:
        """Start ``argv`` (e.g. ``["-m", "wim_sim.node", "--ros-args", ...]`` run by python)."""
        out = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 (closed with the process)
        proc = subprocess.Popen(
            [PYTHON, *argv], env=self.env, stdout=out, stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        out.close()
        self._procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text(errors="replace")

    def poll_alive(self, name: str) -> bool:
        return self._procs[name].poll() is None

    def signal(self, name: str, sig: int) -> None:
        os.killpg(self._procs[name].pid, sig)

    def wait(self, name: str, timeout_s: float = 10.0) -> int:
        """Wait for ``name`` to exit by itself; its exit code (SIGKILLed after the timeout)."""
        proc = self._procs[name]
        try:
            code = proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return self.stop(name)
        del self._procs[name]
        return code

    def kill(self, name: str) -> None:
        """SIGKILL the whole group of ``name`` (a crash, as the restart test needs)."""
        proc = self._procs.pop(name)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)

    def stop(self, name: str, timeout_s: float = 10.0) -> int:
        """SIGINT the group of ``name``, wait, SIGKILL if it is still there; its exit code."""
        proc = self._procs.pop(name)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGINT)
        try:
            return proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
            return -signal.SIGKILL

    def stop_all(self) -> None:
        for name in list(self._procs):
            self.stop(name)


class Listener(BackgroundNode):
    """A test-side rclpy node on the test's domain, spinning in a thread.

    ``subscribe(topic, type, qos)`` collects every message (with its arrival time,
    ``time.monotonic()``) under ``messages[topic]``.
    """

    def __init__(self, domain_id: int) -> None:
        self.messages: dict[str, list] = defaultdict(list)
        self.arrivals: dict[str, list[float]] = defaultdict(list)
        self._lock = threading.Lock()
        super().__init__("test_listener", domain_id)

    def subscribe(self, topic: str, msg_type: type, qos: object) -> None:
        def _on(msg: object) -> None:
            with self._lock:
                self.messages[topic].append(msg)
                self.arrivals[topic].append(time.monotonic())

        self.node.create_subscription(msg_type, topic, _on, qos)

    def publisher(self, topic: str, msg_type: type, qos: object) -> object:
        return self.node.create_publisher(msg_type, topic, qos)

    def got(self, topic: str) -> list:
        assert self.error is None, f"the listener's spin failed: {self.error!r}"
        with self._lock:
            return list(self.messages[topic])

    def wait_for_publishers(self, topic: str, count: int, timeout_s: float = 20.0) -> None:
        wait_until(lambda: self.node.count_publishers(topic) >= count, timeout_s,
                   f"{count} publisher(s) on {topic}")

    def wait_for_subscribers(self, topic: str, count: int, timeout_s: float = 20.0) -> None:
        wait_until(lambda: self.node.count_subscribers(topic) >= count, timeout_s,
                   f"{count} subscriber(s) on {topic}")


@pytest.fixture(scope="session", autouse=True)
def _dds_env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """This process (the test-side listener) uses the same transports as the nodes."""
    env = {**_DDS_ENV, "ROS_LOG_DIR": str(tmp_path_factory.mktemp("ros_log"))}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    yield
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


@pytest.fixture
def domain_id() -> int:
    return fresh_domain_id()


@pytest.fixture
def ros_env(domain_id: int, tmp_path: Path) -> dict[str, str]:
    """The environment every node process of the test runs with."""
    env = dict(os.environ)
    env.update(_DDS_ENV)
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_LOG_DIR"] = str(tmp_path / "ros_log")
    env["WIM_STATE_DIR"] = str(tmp_path / "state")  # the estimator's journal, per test
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture
def procs(ros_env: dict[str, str], tmp_path: Path) -> Iterator[Processes]:
    manager = Processes(ros_env, tmp_path)
    try:
        yield manager
    finally:
        manager.stop_all()


@pytest.fixture
def listener(domain_id: int) -> Iterator[Listener]:
    lis = Listener(domain_id)
    try:
        yield lis
    finally:
        lis.close()
