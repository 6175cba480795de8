"""Pictures of one estimated passage, as PNG (matplotlib, Agg backend).

- ``<passage>-signals.png``: every load-cell channel, the samples the solver used
  and the signal it fitted (basis x estimated loads + channel offset), the
  moments the axles passed the section's middle marked and numbered from 0 as
  in the tables; the title carries the speed.
- ``<passage>-loads.png``: the axle loads (t) with error bars of two standard
  errors against the axle limit, wheel loads when both rails are instrumented;
  below, each vehicle's gross mass against the wagon limit.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from wim_estimator.alarms import AlarmLimits
from wim_estimator.estimate import PassageFit
from wim_msgs_py.records import G_MPS2, SiteInfo

K_SIGMA = 2.0  # error bars: +- K_SIGMA standard errors (about 95 %)


def pyplot():  # noqa: ANN201 - matplotlib.pyplot
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _t(load_n: float | np.ndarray) -> float | np.ndarray:
    return np.asarray(load_n) / (G_MPS2 * 1000.0)


def file_stem(passage_id: str) -> str:
    """A passage id as a safe file name."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", passage_id) or "passage"


def title_of(fit: PassageFit) -> str:
    rep = fit.report
    return (f"{rep.passage_id}: {rep.speed_mps * 3.6:.1f} km/h ({rep.speed_mps:.2f} m/s), "
            f"mode {rep.mode}, {len(rep.axles)} axles")


def plot_signals(fit: PassageFit, site: SiteInfo, path: Path) -> Path:
    """Measured and fitted signal of every channel of every rail (kN over time)."""
    plt = pyplot()
    panels = [(rail, k) for rail, rf in fit.rails.items() for k in range(rf.channels.size)]
    n_cols = 2 if len(panels) > 5 else 1
    n_rows = -(-len(panels) // n_cols)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(6 * n_cols, 1.5 * n_rows + 1),
                             sharex=True, squeeze=False)
    t_axle = [(a.index, (a.stamp_ns - fit.report.start_ns) * 1e-9) for a in fit.report.axles]
    for n, (rail, k) in enumerate(panels):
        rf = fit.rails[rail]
        ax = axes[n % n_rows, n // n_rows] if n_cols > 1 else axes[n, 0]
        info = site.channels[int(rf.channels[k])]
        y = rf.samples[k]
        ax.plot(rf.t_s, y * 1e-3, lw=0.5, color="0.6", label="measured")
        ax.plot(rf.t_s, (y - rf.solution.residual[k]) * 1e-3, lw=1.0, color="C0",
                label="fitted")
        if not rf.solution.channel_used[k]:
            ax.set_facecolor("#fbe9e9")  # dropped as unhealthy: not in the fit
        ax.text(0.005, 0.95, f"{info.name} ({rail}, x = {info.x_m:.2f} m)", fontsize=7,
                transform=ax.transAxes, va="top")
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
        for i, t in t_axle:
            ax.axvline(t, color="C3", lw=0.4, alpha=0.5)
            if n % n_rows == 0:
                ax.annotate(str(i), (t, 1.0), xycoords=("data", "axes fraction"),
                            fontsize=6, ha="center", va="bottom", color="C3")
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    for ax in axes[-1]:
        ax.set_xlabel("time from the passage start (s)", fontsize=8)
    fig.supylabel("load cell (kN)", fontsize=8)
    fig.suptitle(title_of(fit) + "  (axles numbered from 0)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _frame(ax: object, value: np.ndarray, err: np.ndarray, limit: float) -> None:
    """Y range over the values, their error bars and the limit (5 % margins): the bars
    of a few hundredths of a tonne stay visible next to a 22.5 t limit."""
    lo = min(float(np.min(value - err)), limit) if value.size else 0.0
    hi = max(float(np.max(value + err)), limit) if value.size else limit
    pad = 0.05 * max(hi - lo, 0.01 * hi)
    ax.set_ylim(lo - pad, hi + pad)


def plot_loads(fit: PassageFit, path: Path, limits: AlarmLimits | None = None) -> Path:
    """Axle (and wheel) loads with +-2 standard errors against the limits; vehicle masses."""
    lim = limits or AlarmLimits()
    rep = fit.report
    plt = pyplot()
    fig, (ax, av) = plt.subplots(2, 1, figsize=(max(6.0, 0.35 * len(rep.axles) + 3), 6.5),
                                 gridspec_kw={"height_ratios": [3, 2]})
    idx = np.array([a.index for a in rep.axles])
    load = _t([a.load_n for a in rep.axles])
    std = _t([a.std_n for a in rep.axles])
    ax.errorbar(idx, load, yerr=K_SIGMA * std, fmt="o", ms=4, capsize=3, color="C0",
                label=f"axle load ± {K_SIGMA:g} std")
    for side, marker, colour in (("left", "<", "C2"), ("right", ">", "C4")):
        wheels = [(a.index, getattr(a, f"{side}_n")) for a in rep.axles
                  if getattr(a, f"{side}_n") is not None]
        if wheels:
            i, w = zip(*wheels, strict=True)
            ax.plot(i, _t(w), marker, ms=4, ls="none", color=colour, label=f"{side} wheel")
    ax.axhline(_t(lim.axle_load_n), color="C3", lw=1.0,
               label=f"axle limit {_t(lim.axle_load_n):.1f} t")
    ax.axhline(_t(lim.warn_fraction * lim.axle_load_n), color="C1", lw=0.8, ls="--",
               label=f"warning {100 * lim.warn_fraction:g} %")
    ax.set_xticks(idx)
    ax.set_xlabel("axle (numbered from 0, as in the tables)", fontsize=8)
    ax.set_ylabel("load (t)", fontsize=8)
    _frame(ax, load, K_SIGMA * std, _t(lim.axle_load_n))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    ax.set_title(title_of(fit), fontsize=9)
    vi = np.arange(len(rep.vehicles))
    gross = _t([v.load_n for v in rep.vehicles])
    gross_err = K_SIGMA * _t([v.std_n for v in rep.vehicles])
    av.errorbar(vi, gross, yerr=gross_err, fmt="s", ms=5, capsize=3, color="C0",
                label=f"gross ± {K_SIGMA:g} std")
    av.axhline(_t(lim.wagon_gross_n), color="C3", lw=1.0,
               label=f"wagon limit {_t(lim.wagon_gross_n):.0f} t")
    av.set_xticks(vi, [f"{v.index}: {v.vehicle_id}" if v.vehicle_id else str(v.index)
                       for v in rep.vehicles], fontsize=7)
    av.set_xlabel("vehicle (numbered from 0)", fontsize=8)
    av.set_ylabel("gross mass (t)", fontsize=8)
    _frame(av, gross, gross_err, _t(lim.wagon_gross_n))
    av.grid(alpha=0.3)
    av.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_passage(fit: PassageFit, site: SiteInfo, out_dir: Path,
                 limits: AlarmLimits | None = None) -> list[Path]:
    """Both pictures of one passage into ``out_dir`` (created)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = file_stem(fit.report.passage_id)
    return [plot_signals(fit, site, out_dir / f"{stem}-signals.png"),
            plot_loads(fit, out_dir / f"{stem}-loads.png", limits)]
