"""Simulated runs -> rosbag2 MCAP bags, with the pipeline's topics (``wim_msgs_py.bagio``).

``write_run_bag(run, path)`` writes one run as the site would stream it: the
raw blocks, the impact channels' blocks (when the site has shear bridges: 0.1 s
each, nothing between runs), axle detections, RFID reads, the site (latched) and the
ground truth. ``write_runs_bag(runs, path)`` writes several runs of one site back to
back as one continuous acquisition: the samples between two runs are the
empty track (zero load through each channel's sensor chain: bias and noise),
so blocks follow each other without a gap in time. ``back_to_back(scenarios,
gap_s)`` simulates a list of scenarios so that each starts ``gap_s`` after the
previous one's last sample.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np
import yaml

from wim_msgs_py.bag import BagInfo
from wim_msgs_py.bagio import write_records_bag
from wim_msgs_py.errors import RecordError
from wim_msgs_py.records import SampleBlock
from wim_sim import sensors
from wim_sim.run import SimRun, iter_strain_blocks, run_scenario
from wim_sim.scenario import load_scenario, parse_scenario
from wim_sim.traffic import run_end_ns

DEFAULT_BLOCK_SAMPLES = 100  # the sim node's default: 10 blocks/s at 1 kHz


def write_run_bag(
    run: SimRun,
    path: str | Path,
    *,
    block_samples: int = DEFAULT_BLOCK_SAMPLES,
    namespace: str = "",
    compression: str = "zstd",
) -> BagInfo:
    """Write one simulated run as a bag directory (see ``write_records_bag``)."""
    return write_runs_bag([run], path, block_samples=block_samples, namespace=namespace,
                          compression=compression)


def write_runs_bag(
    runs: Sequence[SimRun],
    path: str | Path,
    *,
    gap_seed: int = 0,
    block_samples: int = DEFAULT_BLOCK_SAMPLES,
    namespace: str = "",
    compression: str = "zstd",
) -> BagInfo:
    """Write runs of one site, in time order, as one continuous bag.

    Parameters
    ----------
    runs : simulated runs of the same site, each starting a whole number of
        samples (>= 0) after the previous one's last sample (``back_to_back``).
    path : bag directory to create.
    gap_seed : seed of the empty-track noise between runs.
    block_samples : samples per block (per channel); blocks run on across runs.
    namespace, compression : as ``write_records_bag``.
    """
    if not runs:
        raise RecordError("runs", "is empty")
    site = runs[0].site
    for i, r in enumerate(runs[1:], 1):
        if r.site != site:
            raise RecordError(f"runs[{i}].site", "differs from runs[0].site: one site per bag")
    return write_records_bag(
        path, site,
        continuous_blocks(runs, np.random.default_rng(gap_seed), block_samples),
        [d for r in runs for d in r.detections if d.stamp_ns >= 0],
        [v for r in runs for v in r.vehicle_reads],
        [r.truth for r in runs],
        namespace=namespace, compression=compression,
        strain_blocks=(b for r in runs for b in iter_strain_blocks(r)),
    )


def continuous_blocks(
    runs: Sequence[SimRun], rng: np.random.Generator, block_samples: int = DEFAULT_BLOCK_SAMPLES
) -> Iterator[SampleBlock]:
    """The runs' samples and the empty track between them, as consecutive blocks.

    Block k starts at sample ``k * block_samples`` of the whole stream (its
    stamp: the first run's start plus that many periods); the last may be short.
    ``rng`` draws the empty-track bias and noise.
    """
    if block_samples < 1:
        raise RecordError("block_samples", f"must be >= 1, got {block_samples}")
    site = runs[0].site
    rate = site.sample_rate_hz
    start_ns = runs[0].start_ns + round(float(runs[0].sample_t_s[0]) * 1e9)
    pieces = []
    for i, r in enumerate(runs):
        if i:
            gap = _gap_samples(runs[i - 1], r, i)
            if gap:
                pieces.append(empty_track(runs[i - 1], gap, rng))
        pieces.append(r.samples)
    stream = np.concatenate(pieces, axis=1)
    for k in range(0, stream.shape[1], block_samples):
        yield SampleBlock(
            stamp_ns=start_ns + round(k * 1e9 / rate), rate_hz=rate,
            channels=site.channel_names, data=stream[:, k : k + block_samples],
        )


def _gap_samples(previous: SimRun, run: SimRun, index: int) -> int:
    """Samples between the end of ``previous`` and the start of ``run`` (a whole number)."""
    rate = run.site.sample_rate_hz
    gap_ns = run.start_ns + round(float(run.sample_t_s[0]) * 1e9) - run_end_ns(previous)
    n = round(gap_ns * rate / 1e9)
    if n < 0 or abs(n * 1e9 / rate - gap_ns) > 1.0:  # 1 ns: stamps are rounded to the ns
        raise RecordError(f"runs[{index}].start_ns", f"must be a whole number >= 0 of samples "
                          f"after runs[{index - 1}] ends, got {gap_ns} ns")
    return n


def empty_track(run: SimRun, n_samples: int, rng: np.random.Generator) -> np.ndarray:
    """(n_ch, n_samples) what the channels of ``run``'s site record with no train.

    Zero load through the scenario's sensor chain of each channel kind (bias
    with a random sign per channel, noise, quantisation); the bias signs are
    drawn anew, so they may differ from the run's (by 2 x bias, far below the noise).
    """
    scenario = parse_scenario(yaml.safe_load(run.scenario_yaml))
    out = np.empty((len(run.site.channels), n_samples))
    cells = np.array([c.kind == "load_cell" for c in run.site.channels])
    for mask, spec in ((cells, scenario.sensors.load_cell),
                       (~cells, scenario.sensors.strain_gauge)):
        if mask.any():
            out[mask] = sensors.disturb(np.zeros((int(mask.sum()), n_samples)), spec, rng)
    return out


def back_to_back(
    scenarios: Sequence[tuple[str | Path, Mapping[str, object]]], gap_s: float
) -> list[SimRun]:
    """Simulate ``(scenario, overrides)`` pairs one after the other, ``gap_s`` apart.

    The first keeps its own ``start_ns``; each next one starts ``gap_s``
    (rounded to whole samples) after the previous one's last sample.
    """
    if not gap_s >= 0:
        raise RecordError("gap_s", f"must be >= 0, got {gap_s}")
    runs: list[SimRun] = []
    for name, overrides in scenarios:
        over = dict(overrides)
        if runs:
            prev = runs[-1]
            rate = prev.site.sample_rate_hz
            over["start_ns"] = run_end_ns(prev) + round(round(gap_s * rate) * 1e9 / rate)
        runs.append(run_scenario(load_scenario(name, over)))
    return runs

