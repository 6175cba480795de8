"""A whole simulated passage: scenario -> track, train, physics, sensors, detectors, truth.

``run_scenario(scenario)`` is the one chain every user of the simulator calls (the
``wim-sim`` tool, the sim node, the benchmarks); ``iter_blocks(run)`` streams its
samples as ``SampleBlock`` records.

Seeds: the scenario seed feeds a ``numpy.random.SeedSequence`` whose children seed,
in this order, the track perturbation (one child per rail, left then right), the
irregularity (unless it has its own seed; the right rail's profile uses seed + 1),
the load cells, the strain gauges, the axle counter, the RFID reader and the impact
bridges, so changing one disturbance does not reshuffle the others.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace

import numpy as np

from wim_model.vehicles import Train
from wim_msgs_py.records import (
    CHANNEL_KINDS,
    RAILS,
    AxleDetection,
    AxleTruth,
    ChannelInfo,
    ImpactChannels,
    SampleBlock,
    ShearBridge,
    SiteInfo,
    TrainTruth,
    VehicleRead,
)
from wim_sim import detectors, sensors
from wim_sim.scenario import Scenario, build_train

Progress = Callable[[float], None]  # fraction done, 0..1

_GAUGE_PREFIX = {"bending_strain": "bend", "shear_strain": "shear"}


@dataclass(frozen=True, eq=False)
class SimRun:
    """Everything one simulated passage produced.

    Attributes
    ----------
    scenario_yaml : the scenario as run (overrides applied), YAML text.
    site : channels (name, x, rail, kind, range), sample rate, nominal sensor G(s),
        counter heads, RFID position, track preset.
    start_ns : epoch of t = 0 (ns); sample k is at start_ns + round(sample_t_s[k] 1e9).
    sample_t_s : (n_s,) sample times (s), 0 first.
    samples : (n_ch, n_s) recorded values in the channel units (N, strain).
    detections, vehicle_reads : axle-counter and RFID records, by time.
    truth : the train's ground truth (static axle and wheel loads, vehicles, flats).
    true_channels : (n_ch, n_s) the true (pre-sensor) channel values at the sample times.
    front_x_m : (n_s,) position of the train's front buffer at the sample times, site
        frame (m).
    axle_offsets_m : (n_axles,) each axle's distance behind the front buffer (m);
        ``axle_x_m`` = front_x_m - axle_offsets_m, built only when asked for (a 400-axle
        train would otherwise carry 200 MB of positions through every run).
    contact_rails : rails simulated, one per row of ``contact_force_n``.
    contact_force_n : (n_rails, n_axles, n_s) wheel-rail contact force of each wheel (N);
        for model (a) a read-only broadcast of the static wheel loads (no memory).
    track_x_m : (start, end) of the modelled rail (m).
    impact_samples : (n_bridges, n_i) the impact channels (``site.impacts``: shear
        bridges, strain difference), sample k at start_ns + k / impacts.sample_rate_hz;
        None without impact bridges.
    """

    scenario_yaml: str
    site: SiteInfo
    start_ns: int
    sample_t_s: np.ndarray
    samples: np.ndarray
    detections: tuple[AxleDetection, ...]
    vehicle_reads: tuple[VehicleRead, ...]
    truth: TrainTruth
    true_channels: np.ndarray
    front_x_m: np.ndarray
    axle_offsets_m: np.ndarray
    contact_rails: tuple[str, ...]
    contact_force_n: np.ndarray
    track_x_m: tuple[float, float]
    impact_samples: np.ndarray | None = None

    @property
    def axle_x_m(self) -> np.ndarray:
        """(n_axles, n_s) axle positions at the sample times, site frame (m)."""
        return self.front_x_m[None, :] - np.asarray(self.axle_offsets_m)[:, None]

    @property
    def duration_s(self) -> float:
        """Time covered by the samples (s): n_s / rate."""
        return self.sample_t_s.size / self.site.sample_rate_hz

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SimRun):
            return NotImplemented
        arrays = (
            "sample_t_s",
            "samples",
            "true_channels",
            "front_x_m",
            "axle_offsets_m",
            "contact_force_n",
        )
        plain = (
            "scenario_yaml",
            "site",
            "start_ns",
            "detections",
            "vehicle_reads",
            "truth",
            "contact_rails",
            "track_x_m",
        )
        same_impacts = (self.impact_samples is None) == (other.impact_samples is None) and (
            self.impact_samples is None
            or np.array_equal(self.impact_samples, other.impact_samples))
        return same_impacts and all(getattr(self, k) == getattr(other, k) for k in plain) and all(
            np.array_equal(getattr(self, k), getattr(other, k)) for k in arrays
        )


def iter_blocks(run: SimRun, block_samples: int = 100) -> Iterator[SampleBlock]:
    """The recorded samples as consecutive blocks of ``block_samples`` (the last may be short).

    Each block's ``stamp_ns`` is the time of its first sample.
    """
    if block_samples < 1:
        raise ValueError(f"block_samples must be >= 1, got {block_samples}")
    names = run.site.channel_names
    for k in range(0, run.sample_t_s.size, block_samples):
        yield SampleBlock(
            stamp_ns=run.start_ns + round(float(run.sample_t_s[k]) * 1e9),
            rate_hz=run.site.sample_rate_hz,
            channels=names,
            data=run.samples[:, k : k + block_samples],
        )


def iter_strain_blocks(run: SimRun, block_s: float = 0.1) -> Iterator[SampleBlock]:
    """The impact channels (``wim/rail_strain/raw``) as consecutive blocks of ``block_s``
    seconds (the last may be short); none without impact bridges."""
    imp = run.site.impacts
    if imp is None or run.impact_samples is None:
        return
    n = max(1, round(block_s * imp.sample_rate_hz))
    for k in range(0, run.impact_samples.shape[1], n):
        yield SampleBlock(stamp_ns=run.start_ns + round(k * 1e9 / imp.sample_rate_hz),
                          rate_hz=imp.sample_rate_hz, channels=imp.channel_names,
                          data=run.impact_samples[:, k:k + n])


def impact_channels(scenario: Scenario) -> ImpactChannels | None:
    """The site's shear bridges (``sb_<rail>_<crib>``) of the scenario, None without."""
    spec = scenario.sensors.impact_bridges
    if spec is None:
        return None
    from wim_model.track import track_preset

    a = track_preset(scenario.track.preset).sleeper_spacing_m
    bridges = tuple(
        ShearBridge(name=f"sb_{rail[0]}_{i:02d}", rail=rail,
                    x_a_m=float(spec.first_sleeper_x_m + i * a + spec.inset_m),
                    x_b_m=float(spec.first_sleeper_x_m + (i + 1) * a - spec.inset_m),
                    range=spec.range_strain)
        for rail in scenario.sensors.rails for i in range(spec.n_cribs))
    return ImpactChannels(bridges, spec.sample_rate_hz, spec.bandwidth_hz)


# --- the train ---------------------------------------------------------------------------


@dataclass(frozen=True)
class AxleTable:
    """What the detectors and the ground truth read of a simulated train (arrays per
    axle; not the estimator's `wim_estimator.kinematics.TrainLayout`, which is what the
    RFID reads tell of a train)."""

    axle_offsets_m: np.ndarray
    axle_loads_n: np.ndarray
    left_share: np.ndarray
    vehicle_index: np.ndarray
    flat_m: np.ndarray  # (n_axles, 2) flat length on the left, right wheel (m)
    tags: tuple[detectors.VehicleTag, ...]

    @property
    def has_flats(self) -> bool:
        return bool(np.any(self.flat_m > 0))


def axle_table(train: Train) -> AxleTable:
    """Per-axle arrays and RFID tags of ``train``."""
    flat = np.zeros((train.n_axles, 2))
    k = 0
    for v in train.vehicles:
        for a in range(v.n_axles):
            f = v.flats[a] if v.flats else None
            if f is not None:
                flat[k, 0 if f.side == "left" else 1] = f.length_m
            k += 1
    loads = train.static_axle_loads_n
    tags = tuple(
        detectors.VehicleTag(
            vehicle_id=v.vehicle_id,
            vehicle_type=v.vehicle_type,
            length_m=v.length_m,
            axle_offsets_m=tuple(v.axle_offsets_m),
            front_offset_m=float(front),
        )
        for v, front in zip(train.vehicles, train.vehicle_front_offsets_m, strict=True)
    )
    return AxleTable(
        axle_offsets_m=train.axle_offsets_m,
        axle_loads_n=loads,
        left_share=train.static_wheel_loads_n("left") / loads,
        vehicle_index=train.vehicle_index,
        flat_m=flat,
        tags=tags,
    )


# --- the chain ---------------------------------------------------------------------------


def _seeds(scenario: Scenario) -> list[np.random.SeedSequence]:
    # the 7th child (the impact bridges) came later: children 0-5 are what they were
    return np.random.SeedSequence(scenario.seed).spawn(7)


def _int_seed(seq: np.random.SeedSequence) -> int:
    return int(seq.generate_state(1)[0])


def _track(scenario: Scenario, seed: np.random.SeedSequence, rail: str) -> object:
    """The "true" line under one rail: each rail has its own perturbation draw."""
    from wim_model.track import build_track, track_preset

    spec = scenario.track
    params = replace(track_preset(spec.preset), n_instrumented=scenario.sensors.n_sleepers)
    if spec.elements_per_bay is not None:
        params = replace(params, elements_per_bay=spec.elements_per_bay)
    if spec.beam is not None:
        params = replace(params, rail=replace(params.rail, beam=spec.beam))
    rail_seed = seed.spawn(len(RAILS))[RAILS.index(rail)]
    return build_track(params, perturb=spec.perturb, seed=_int_seed(rail_seed))


def channels(scenario: Scenario, sleeper_x_m: np.ndarray) -> tuple[ChannelInfo, ...]:
    """The site's channels: load cells rail by rail (``lc_l_00``...), then strain gauges.

    ``sleeper_x_m`` are the instrumented sleeper positions (m).
    """
    s = scenario.sensors
    out = [
        ChannelInfo(
            name=f"lc_{rail[0]}_{i:02d}",
            x_m=float(x),
            rail=rail,
            kind="load_cell",
            unit="N",
            range=s.load_cell.range_n,
        )
        for rail in s.rails
        for i, x in enumerate(sleeper_x_m)
    ]
    count: dict[tuple[str, str], int] = {}
    for g in s.strain_gauges:
        i = count[(g.kind, g.rail)] = count.get((g.kind, g.rail), -1) + 1
        out.append(
            ChannelInfo(
                name=f"{_GAUGE_PREFIX[g.kind]}_{g.rail[0]}_{i:02d}",
                x_m=g.x_m,
                rail=g.rail,
                kind=g.kind,
                unit="1",
                range=s.strain_gauge.range_strain,
            )
        )
    return tuple(out)


def motion_of(scenario: Scenario) -> object:
    """The ``Motion`` of the scenario (front buffer placed by ``lead_in_m`` if not given)."""
    from wim_model.simulate import Motion

    m = scenario.motion
    x0 = m.x_front0_m
    if x0 is None:
        x0 = min(scenario.rfid.x_m, *scenario.counter.heads_x_m.values()) - m.lead_in_m
    return Motion(speed_mps=m.speed_mps, accel_mps2=m.accel_mps2, x_front0_m=x0,
                  stop_s=math.inf if m.stop_s is None else m.stop_s,
                  restart_accel_mps2=m.restart_accel_mps2)


def end_time_s(
    scenario: Scenario, motion: object, layout: AxleTable, section_end_m: float
) -> float:
    """When the last axle is ``end_margin_m`` past the section and every detector (s).

    A reversing train ends when its front buffer is back where it started; a braking
    train that stops for good ends 1 s after it stops.
    """
    x_end = max(section_end_m, scenario.rfid.x_m, *scenario.counter.heads_x_m.values())
    x_end += scenario.sim.end_margin_m
    t = float(motion.time_at(x_end + layout.axle_offsets_m[-1]))
    if math.isnan(t):
        t = float(motion.time_back_at(motion.x_front0_m))
    if math.isnan(t):  # stops before: hold 1 s at rest
        t = motion.stop_time_s + 1.0
    return t


def _profile(scenario: Scenario, seed: np.random.SeedSequence, track: object, rail: str) -> object:
    if scenario.irregularity.psd is None:
        return None
    from wim_model.irregularity import random_profile

    irr = scenario.irregularity
    base = irr.seed if irr.seed is not None else _int_seed(seed)
    return random_profile(
        track.x_start_m, track.x_end_m, seed=base + RAILS.index(rail), psd=irr.psd
    )


@dataclass(frozen=True, eq=False)
class _Physics:
    """The simulator's histories of every channel, on its own time grid."""

    t_s: np.ndarray  # (n_t,)
    true: np.ndarray  # (n_ch, n_t), channel order
    front_m: np.ndarray  # (n_t,) front buffer position
    contact_n: list[np.ndarray]  # per rail (n_axles, n_t); empty for model (a)
    impacts: np.ndarray | None = None  # (n_bridges, n_t) true strain differences


def _simulate_rails(
    scenario: Scenario,
    tracks: dict[str, object],
    train: Train,
    motion: object,
    chans: tuple[ChannelInfo, ...],
    t_end_s: float,
    profile_seed: np.random.SeedSequence,
    report: Progress,
) -> _Physics:
    """One ``simulate`` per instrumented rail; the channels' true histories."""
    from wim_model.simulate import Probes, simulate

    rails = scenario.sensors.rails
    rows: dict[str, np.ndarray] = {}
    contact = []
    imp = impact_channels(scenario)
    dt_s, step_s = scenario.sim.dt_s, None
    if imp is not None:  # the bridges' rate out; the usual step where no strike is near
        dt_s = 1.0 / imp.sample_rate_hz
        step_s = None if scenario.model == "a" else max(dt_s, scenario.sim.dt_s or 1e-3)
    for r, rail in enumerate(rails):
        mine = [c for c in chans if c.rail == rail]
        by_kind = {k: [c for c in mine if c.kind == k] for k in CHANNEL_KINDS}
        bridges = () if imp is None else imp.on_rail(rail)
        gauges = [c.x_m for c in by_kind["shear_strain"]]
        probes = Probes(
            sleeper_x_m=tuple(c.x_m for c in by_kind["load_cell"]),
            bending_x_m=tuple(c.x_m for c in by_kind["bending_strain"]),
            shear_x_m=(*gauges, *(x for b in bridges for x in (b.x_a_m, b.x_b_m))),
        )
        resp = simulate(
            tracks[rail],
            train,
            motion,
            model=scenario.model,
            probes=probes,
            dt_s=dt_s,
            step_s=step_s,
            t_end_s=t_end_s,
            profile=_profile(scenario, profile_seed, tracks[rail], rail),
            side=rail,
            progress=lambda f, r=r: report(0.02 + 0.9 * (r + f) / len(rails)),
        )
        shear = np.asarray(resp.shear_strain)
        for kind, values in (
            ("load_cell", resp.sleeper_force_n),
            ("bending_strain", resp.bending_strain),
            ("shear_strain", shear[:len(gauges)]),
        ):
            rows.update(zip((c.name for c in by_kind[kind]), np.asarray(values), strict=True))
        pairs = shear[len(gauges):]
        rows.update(zip((b.name for b in bridges), pairs[0::2] - pairs[1::2], strict=True))
        if scenario.model != "a":  # (a): the static loads, no need to keep the copy
            contact.append(np.asarray(resp.contact_force_n))
    return _Physics(
        t_s=np.asarray(resp.t_s),
        true=np.array([rows[c.name] for c in chans]),
        front_m=np.asarray(resp.front_m),
        contact_n=contact,
        impacts=None if imp is None else np.array([rows[n] for n in imp.channel_names]),
    )


def _record_impacts(scenario: Scenario, phys: _Physics, imp: ImpactChannels,
                    rng: np.random.Generator) -> np.ndarray:
    """The bridges' samples: the chain's second-order G(s) (zeta 0.7), then the noise of
    two gauges (sqrt(2) x ``noise_ue`` rms)."""
    from wim_model.sensor import apply_bandwidth
    from wim_msgs_py.records import SensorDynamics

    spec = scenario.sensors.impact_bridges
    _, true = sensors.resample(phys.t_s, phys.impacts, imp.sample_rate_hz)
    out = apply_bandwidth(true, 1.0 / imp.sample_rate_hz,
                          SensorDynamics(bandwidth_hz=imp.bandwidth_hz, zeta=0.7))
    return out + rng.normal(0.0, math.sqrt(2.0) * spec.noise_ue * 1e-6, out.shape)


def _record(
    scenario: Scenario,
    phys: _Physics,
    chans: tuple[ChannelInfo, ...],
    cell_rng: np.random.Generator,
    gauge_rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sample_t_s, samples, true values at the sample times) of every channel."""
    s = scenario.sensors
    sample_t, true_out = sensors.resample(phys.t_s, phys.true, s.sample_rate_hz)
    samples = np.empty(true_out.shape)
    cells = np.array([c.kind == "load_cell" for c in chans])
    for mask, spec, rng in ((cells, s.load_cell, cell_rng), (~cells, s.strain_gauge, gauge_rng)):
        if mask.any():
            samples[mask] = sensors.measure(phys.t_s, phys.true[mask], spec, rng)[1]
    return sample_t, samples, true_out


def run_scenario(scenario: Scenario, progress: Progress | None = None) -> SimRun:
    """Simulate the scenario's passage and record it as the site would.

    Parameters
    ----------
    scenario : a validated scenario (``load_scenario``).
    progress : called with the fraction done (0..1) as the run advances.
    """
    report = progress or (lambda _f: None)
    seeds = _seeds(scenario)
    s = scenario.sensors
    tracks = {rail: _track(scenario, seeds[0], rail) for rail in s.rails}
    track = tracks[s.rails[0]]
    train = build_train(scenario.train)
    layout = axle_table(train)
    motion = motion_of(scenario)
    cells_x = np.asarray(track.instrumented_x_m, dtype=np.float64)
    chans = channels(scenario, cells_x)
    t_end = end_time_s(scenario, motion, layout, float(cells_x[-1]))
    report(0.02)
    phys = _simulate_rails(scenario, tracks, train, motion, chans, t_end, seeds[1], report)
    rngs = [np.random.default_rng(q) for q in seeds[2:6]]
    sample_t, samples, true_out = _record(scenario, phys, chans, rngs[0], rngs[1])
    rate = s.sample_rate_hz
    _, front_x = sensors.resample(phys.t_s, phys.front_m[None, :], rate)
    if scenario.model == "a":  # travelling forces: the contact force is the static load
        static = np.array([train.static_wheel_loads_n(rail) for rail in s.rails])
        contact_out = np.broadcast_to(static[:, :, None], (*static.shape, sample_t.size))
    else:
        contact_out = np.array([sensors.resample(phys.t_s, c, rate)[1] for c in phys.contact_n])

    dets = detectors.axle_counter(
        layout.axle_offsets_m,
        motion,
        scenario.counter.heads_x_m,
        jitter_s=scenario.counter.jitter_s,
        rng=rngs[2],
        start_ns=scenario.start_ns,
        t_end_s=float(sample_t[-1]),
    )
    reads = detectors.rfid_reads(
        layout.tags,
        motion,
        scenario.rfid.x_m,
        speed_bias_pct=scenario.rfid.speed_bias_pct,
        speed_sigma_pct=scenario.rfid.speed_sigma_pct,
        rng=rngs[3],
        start_ns=scenario.start_ns,
        t_end_s=float(sample_t[-1]),
    )
    site = SiteInfo(
        site_id=f"sim-{scenario.name}",
        channels=chans,
        sample_rate_hz=rate,
        sensor=s.load_cell.dynamics,
        counter_heads_x_m=dict(scenario.counter.heads_x_m),
        rfid_x_m=scenario.rfid.x_m,
        track_preset=scenario.track.preset,
        impacts=impact_channels(scenario),
    )
    impacts = None if site.impacts is None else _record_impacts(
        scenario, phys, site.impacts, np.random.default_rng(seeds[6]))
    run = SimRun(
        scenario_yaml=scenario.to_yaml(),
        site=site,
        start_ns=scenario.start_ns,
        sample_t_s=sample_t,
        samples=samples,
        detections=tuple(dets),
        vehicle_reads=tuple(reads),
        truth=_truth(scenario, motion, layout, site.site_id),
        true_channels=true_out,
        front_x_m=front_x[0],
        axle_offsets_m=np.asarray(layout.axle_offsets_m, dtype=np.float64),
        contact_rails=s.rails,
        contact_force_n=contact_out,
        track_x_m=(float(track.x_start_m), float(track.x_end_m)),
        impact_samples=impacts,
    )
    report(1.0)
    return run


def _stamp(scenario: Scenario, t_s: float) -> int:
    """ns stamp of a time, -1 when the event never happens (NaN)."""
    return -1 if math.isnan(t_s) else scenario.start_ns + round(t_s * 1e9)


def _truth(scenario: Scenario, motion: object, layout: AxleTable, site_id: str) -> TrainTruth:
    offs = np.asarray(layout.axle_offsets_m)
    t_axle = motion.time_at(offs)
    t_front = float(motion.time_at(0.0))
    loads = np.asarray(layout.axle_loads_n)
    left = loads * np.asarray(layout.left_share)
    axles = tuple(
        AxleTruth(
            index=i,
            vehicle_index=int(layout.vehicle_index[i]),
            offset_m=float(offs[i]),
            load_n=float(loads[i]),
            left_n=float(left[i]),
            right_n=float(loads[i] - left[i]),
            stamp_ns=_stamp(scenario, float(t_axle[i])),
            flat_left_m=float(layout.flat_m[i][0]),
            flat_right_m=float(layout.flat_m[i][1]),
        )
        for i in range(offs.size)
    )
    speed = float(motion.speed_at(t_front)) if not math.isnan(t_front) else 0.0
    return TrainTruth(
        train_id=f"{scenario.name}-{scenario.seed}",
        site_id=site_id,
        stamp_ns=_stamp(scenario, t_front),
        speed_mps=speed,
        accel_mps2=motion.accel_mps2,
        vehicle_ids=tuple(t.vehicle_id for t in layout.tags),
        axles=axles,
    )
