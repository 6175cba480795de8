"""Monte-Carlo campaigns on Dask distributed: a list of seeded cases, one result each.

    run(func, items, workers=2)                  a local cluster of ``workers`` processes
    run(func, items, scheduler="tcp://h:8786")   an existing cluster (``dask scheduler``
                                                 and ``dask worker`` processes)
    run(func, items, workers=1)                  in this process, no cluster (debugging)
    with Campaign(workers, scheduler) as c:      one cluster for several maps
        c.map(func, items)

``func`` must be a module-level function (the workers import it by name) and
``items`` its picklable arguments, each carrying its own seeds: a case's result
depends on its item only, never on which worker ran it or in which order, so
every way of running gives identical results (tests/test_campaign.py runs one
campaign through a separate scheduler and two worker processes and compares).
Results come back in the order of ``items``.

The local cluster's workers start without Dask's default ``MALLOC_TRIM_THRESHOLD_=65536``
(``distributed.nanny.pre-spawn-environ``): setting any glibc malloc threshold switches
off its dynamic mmap threshold, so every numpy array above 128 kB became a fresh
``mmap``/page-fault/``munmap``, and one field-benchmark site took 128 s (54 s of it in
the kernel) instead of 59 s (1.6 s). Workers of an existing cluster are the user's:
``OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 dask worker ADDRESS --nthreads 1 --no-nanny``
(or, with a nanny, a Dask config file that sets that key to null) for the same speed.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from wim_msgs_py import progress

_TRIM_KEY = "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"


@dataclass(frozen=True)
class CampaignStats:
    """What a campaign cost: wall time (s), CPU time of the cases summed over workers
    (s, each case timed in its worker with ``time.process_time``), and the cases."""

    wall_s: float
    cpu_s: float
    cases: int


def _timed(func: Callable[[Any], Any], item: Any) -> tuple[Any, float]:
    t0 = time.process_time()
    out = func(item)
    return out, time.process_time() - t0


class Campaign:
    """Where the cases run, open for several ``map`` calls (one cluster for a whole
    benchmark); a context manager.

    Parameters
    ----------
    workers : processes of the local cluster (one thread each); <= 1 runs in this
        process. Ignored with ``scheduler``.
    scheduler : address of an existing Dask scheduler (``tcp://host:port``), or None.
    """

    def __init__(self, workers: int = 2, scheduler: str | None = None) -> None:
        self.workers, self.scheduler = workers, scheduler
        self._client: Any = None
        self._cluster: Any = None
        self.wall_s = self.cpu_s = 0.0
        self.cases = 0

    def __enter__(self) -> Campaign:
        if self.scheduler is not None or self.workers > 1:
            import dask
            from distributed import Client, LocalCluster

            if self.scheduler is not None:
                self._client = Client(self.scheduler, timeout="30s")
            else:
                # None unsets the variable; the one-thread BLAS settings stay (module doc)
                with dask.config.set({_TRIM_KEY: None}):
                    self._cluster = LocalCluster(
                        n_workers=self.workers, threads_per_worker=1, processes=True,
                        dashboard_address=":0", silence_logs=logging.ERROR)
                self._client = Client(self._cluster)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    def map(self, func: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
        """Every ``func(item)`` in the order of ``items`` (``func`` module-level)."""
        t0 = time.perf_counter()
        items = list(items)
        label = f"{func.__name__.strip('_')} ({len(items)} cases)"
        if self._client is None:
            timed = [_timed(func, i) for i in progress.steps(items, label)]
        else:
            from distributed import as_completed

            # pure=False: equal items (repeated seeds on purpose) stay separate cases
            futures = self._client.map(_timed, [func] * len(items), items, pure=False)
            for _ in progress.steps(as_completed(futures), label, total=len(futures)):
                pass  # the bar counts cases as they finish; gather keeps the order
            timed = self._client.gather(futures)
        self.wall_s += time.perf_counter() - t0
        self.cpu_s += sum(c for _, c in timed)
        self.cases += len(items)
        return [r for r, _ in timed]

    @property
    def stats(self) -> CampaignStats:
        """What the ``map`` calls so far cost."""
        return CampaignStats(self.wall_s, self.cpu_s, self.cases)


def run(func: Callable[[Any], Any], items: Sequence[Any], *, workers: int = 2,
        scheduler: str | None = None) -> tuple[list[Any], CampaignStats]:
    """Every ``func(item)`` in the order of ``items``, and what it cost (`Campaign`)."""
    with Campaign(workers, scheduler) as c:
        return c.map(func, items), c.stats


__all__ = ["Campaign", "CampaignStats", "run"]
