"""The seed's kinds of figures from a written run, as PNG (matplotlib, Agg backend).

- ``sleeper`` (seed Figure 17): the force on one instrumented sleeper over time,
  recorded samples and the true (pre-sensor) force, axle passages marked.
- ``share`` (seed Figure 15): the cumulative share of an axle load carried by the
  nearest 1..n sleepers, from a static solve of the nominal track (load over a
  sleeper and at mid-bay), and from a unit load moving over the chosen cell
  (model (a), the simulator's superposition path) at the run's speed: the
  sleeper forces, which hardly depend on speed (0.5 % of the load at 20 m/s:
  the track is quasi-static there), and what the load cells read through the
  run's G(s) at 5, 10, 20, 40 m/s and the run's speed, which does (the cells
  lag the load: 5 % at 20 m/s, 11 % at 40 m/s for 20 Hz); a second panel shows
  each sleeper's share against its distance from the load.

Axles are numbered from 0, as in the estimator's tables; titles carry the speed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from wim_msgs_py.errors import RecordError
from wim_sim.run import SimRun

KINDS = ("sleeper", "share", "all")


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def default_channel(run: SimRun) -> str:
    """The middle load cell of the first instrumented rail (the seed plots one inner
    sleeper), in increasing x."""
    cells = [c for c in run.site.channels if c.kind == "load_cell"]
    if not cells:
        raise RecordError("channel", "the run has no load-cell channel")
    rail = sorted(cells, key=lambda c: c.rail != "left")[0].rail
    on_rail = sorted((c for c in cells if c.rail == rail), key=lambda c: c.x_m)
    return on_rail[(len(on_rail) - 1) // 2].name


def run_speed_mps(run: SimRun) -> float:
    """The scenario's speed (m/s)."""
    return float(yaml.safe_load(run.scenario_yaml).get("motion", {}).get("speed_mps", 20.0))


def _channel(run: SimRun, channel: str | None) -> int:
    names = run.site.channel_names
    channel = channel or default_channel(run)
    if channel not in names:
        raise RecordError("--channel", f"no channel {channel!r}; channels: {', '.join(names)}")
    return names.index(channel)


def plot_sleeper(run: SimRun, path: Path, channel: str | None = None) -> Path:
    """Figure 17: force on one instrumented sleeper over time (kN)."""
    i = _channel(run, channel)
    info = run.site.channels[i]
    channel = info.name
    scale, unit = (1e-3, "kN") if info.kind == "load_cell" else (1e6, "µε")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(run.sample_t_s, run.samples[i] * scale, lw=0.6, color="0.55", label="recorded")
    ax.plot(
        run.sample_t_s, run.true_channels[i] * scale, lw=1.2, color="C0", label="true (pre-sensor)"
    )
    passes = [
        np.interp(info.x_m, x, run.sample_t_s) for x in run.axle_x_m if x[0] < info.x_m <= x[-1]
    ]
    for k, t in enumerate(passes):
        ax.axvline(t, color="C3", lw=0.5, alpha=0.6)
        ax.annotate(
            str(k),
            (t, 1.0),
            xycoords=("data", "axes fraction"),
            fontsize=7,
            ha="center",
            va="bottom",
            color="C3",
        )
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"{info.kind.replace('_', ' ')} {channel} ({unit})")
    ax.set_title(
        f"{run.site.site_id}, {run_speed_mps(run) * 3.6:.0f} km/h "
        f"({run_speed_mps(run):g} m/s): {channel} at x = {info.x_m:g} m "
        "(axle passages numbered from 0)",
        fontsize=9,
        pad=14,
    )
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def static_share(track: object, load_x_m: float, n: int) -> np.ndarray:
    """Cumulative share (1) of a static point load carried by the nearest 1..n sleepers.

    Parameters
    ----------
    track : a ``wim_model.track.TrackModel``.
    load_x_m : position of the load (m).
    n : how many sleepers, nearest first.

    Returns
    -------
    share : (n,) fraction of the load carried by the k nearest sleepers, k = 1..n.
    """
    res = track.static_solve([(load_x_m, 1.0)])
    order = np.argsort(np.abs(np.asarray(track.sleeper_x_m) - load_x_m), kind="stable")
    return np.cumsum(np.asarray(res.support_force_n)[order[:n]])


def moving_forces(track: object, speed_mps: float, x_m: float, n: int,
                  sensor: object | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Forces (1) on the nearest ``n`` sleepers of a unit load moving at ``speed_mps``
    (model (a), the simulator's ``moving_unit_load_response``), at the moment the load is
    over the sleeper at ``x_m``; with ``sensor`` (a ``SensorDynamics``), as the load cells
    read them through G(s). Returns (sleeper x (m), force), both (n,), nearest first."""
    from wim_model.sensor import apply_bandwidth
    from wim_model.simulate import Probes, moving_unit_load_response

    sx = np.asarray(track.sleeper_x_m)
    near = sx[np.argsort(np.abs(sx - x_m), kind="stable")[:n]]
    dt_s = 0.01 / speed_mps
    resp = moving_unit_load_response(
        track, speed_mps, Probes(sleeper_x_m=tuple(float(x) for x in near)), dt_s
    )
    force = np.asarray(resp.sleeper_force_n)
    if sensor is not None:
        force = apply_bandwidth(force, dt_s, sensor)
    k = int(np.argmin(np.abs(np.asarray(resp.wheel_x_m)[0] - x_m)))
    return near, force[:, k]


def moving_share(track: object, speed_mps: float, x_m: float, n: int,
                 sensor: object | None = None) -> np.ndarray:
    """Cumulative share (1) of the nearest 1..n sleepers (`moving_forces`); shape (n,)."""
    return np.cumsum(moving_forces(track, speed_mps, x_m, n, sensor)[1])


def plot_share(run: SimRun, path: Path, n: int = 10, channel: str | None = None) -> Path:
    """Figure 15: cumulative load share of the nearest 1..n sleepers around ``channel``'s
    sleeper (default: the middle cell of the first rail), and each sleeper's share.

    Static solve of the nominal track (load over the sleeper, at mid-bay); a unit load
    moving at the run's speed (sleeper forces: the track is quasi-static at these
    speeds); the same as the load cells read it through the run's G(s) at 5, 10, 20,
    40 m/s and the run's speed (the cells lag: the share moves behind the load).
    """
    from wim_model.track import TrackParams, build_track

    track = build_track(TrackParams.for_site(run.site))
    a = float(np.diff(track.sleeper_x_m[:2])[0])
    x_mid = float(run.site.channels[_channel(run, channel)].x_m)
    speed = run_speed_mps(run)
    sensor = run.site.sensor
    k = np.arange(1, n + 1)
    plt = _pyplot()
    fig, (ax, ay) = plt.subplots(1, 2, figsize=(11, 4.5))
    ax.plot(k, 100 * static_share(track, x_mid, n), "o", ms=7, mfc="none",
            label="static, load over the sleeper")
    ax.plot(k, 100 * static_share(track, x_mid + a / 2, n), "s-", label="static, load at mid-bay")
    curves = [(f"sleeper forces, moving load {speed:g} m/s", speed, None, "-", "k")]
    if sensor.bandwidth_hz is not None:
        curves += [(f"load cells read, {v:g} m/s ({v * 3.6:.0f} km/h)", v, sensor, "--",
                    f"C{2 + j}")
                   for j, v in enumerate(sorted({5.0, 10.0, 20.0, 40.0, speed} - {0.0}))]
    for label, v, sens, style, colour in curves:
        near, force = moving_forces(track, v, x_mid, n, sens)
        ax.plot(k, 100 * np.cumsum(force), ls=style, color=colour, lw=1.0, label=label)
        order = np.argsort(near)
        ay.plot((near[order] - x_mid) / a, 100 * force[order], ls=style, color=colour,
                marker=".", lw=1.0)
    ax.axhline(100, color="k", lw=0.5)
    ax.set_xlabel("nearest sleepers n")
    ax.set_ylabel("cumulative share of the wheel load (%)")
    ax.set_xticks(k)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    ay.set_xlabel("sleeper, in bays from the load (+: ahead of it)")
    ay.set_ylabel("share of the wheel load (%)")
    ay.grid(alpha=0.3)
    bw = "no G(s)" if sensor.bandwidth_hz is None else \
        f"G(s) {sensor.bandwidth_hz:g} Hz, ζ {sensor.zeta:g}"
    name = run.site.track_preset or "of the site"
    fig.suptitle(f"load distribution at x = {x_mid:g} m, track '{name}', "
                 f"run at {speed * 3.6:.0f} km/h ({speed:g} m/s), {bw}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_run(
    run: SimRun, out: Path, kind: str | None = None, channel: str | None = None
) -> list[Path]:
    """Draw ``kind`` figures of ``run``; ``out`` is a directory, or a ``.png`` for one kind.

    ``kind`` None: ``all`` into a directory, ``sleeper`` into a ``.png``.
    """
    if kind is None:
        kind = "sleeper" if out.suffix.lower() == ".png" else "all"
    if kind not in KINDS:
        raise RecordError("--kind", f"must be one of {', '.join(KINDS)}, got {kind!r}")
    kinds = ("sleeper", "share") if kind == "all" else (kind,)
    if out.suffix.lower() == ".png":
        if len(kinds) > 1:
            raise RecordError("--out", "a single .png takes one --kind (sleeper or share)")
        targets = {kinds[0]: out}
        out.parent.mkdir(parents=True, exist_ok=True)
    else:
        out.mkdir(parents=True, exist_ok=True)
        targets = {k: out / f"{k}.png" for k in kinds}
    written = []
    if "sleeper" in targets:
        written.append(plot_sleeper(run, targets["sleeper"], channel))
    if "share" in targets:
        written.append(plot_share(run, targets["share"], channel=channel))
    return written
