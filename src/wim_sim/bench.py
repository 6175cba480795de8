"""`wim-bench speed`: real-time factors and memory of the simulator (whole chain).

Real-time factor (RTF) = simulated seconds (the recording: samples / rate) / wall
seconds of ``run_scenario`` (track assembly, physics, sensors with G(s), noise and
bias, detectors, ground truth), 1 kHz output, on this machine. The small cases
report the best of ``--repeat`` runs (the first also pays for imports and caches);
the 400-axle case runs once in a fresh subprocess, which also reports its peak
resident memory (``resource.getrusage(RUSAGE_SELF).ru_maxrss``, whole process
including the Python interpreter and numpy/scipy).

    wim-bench speed [--json] [--repeat N]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence

GOALS = {
    "rtf_model_a_paper8": (">=", 20.0),
    "rtf_model_a_400_axles": (">=", 100.0),
    "rtf_model_e_paper8": (">=", 5.0),
    "rtf_model_e_flats": (">=", 1.0),
    "peak_rss_mb_400_axles": ("<=", 500.0),
}
LABELS = {
    "rtf_model_a_paper8": "model (a), paper-8 passage",
    "rtf_model_a_400_axles": "model (a), 100 wagons (400 axles)",
    "rtf_model_e_paper8": "model (e), paper-8, smooth track",
    "rtf_model_e_flats": "model (e), paper-8 with wheel flats",
    "peak_rss_mb_400_axles": "peak RSS of the 400-axle run (MB)",
}

# paper-8's axle loads as an explicit vehicle list, so wheel flats can be added.
_PAPER8_LOADS_T = ([22.0, 22.0, 21.0, 21.0], [9.5, 13.0, 16.5, 17.0])
FLATS_OVERRIDES: Mapping[str, object] = {
    "model": "e",
    "train": {
        "vehicles": [
            {
                "type": "shimmns",
                "id": "wagon-1",
                "axle_loads_t": _PAPER8_LOADS_T[0],
                "flats": [
                    {"axle": 0, "side": "left", "length_m": 0.06, "angle_deg": 0.0},
                    {"axle": 3, "side": "left", "length_m": 0.04, "angle_deg": 120.0},
                ],
            },
            {
                "type": "shimmns",
                "id": "wagon-2",
                "axle_loads_t": _PAPER8_LOADS_T[1],
                "flats": [{"axle": 1, "side": "left", "length_m": 0.05, "angle_deg": 45.0}],
            },
        ]
    },
}
LONG_OVERRIDES: Mapping[str, object] = {
    "model": "a",
    "train": {
        "vehicles": [{"type": "shimmns", "id": f"w{i:03d}", "load": "loaded"} for i in range(100)]
    },
}


def rtf(overrides: Mapping[str, object], repeat: int) -> float:
    """Best real-time factor of ``paper-8`` with ``overrides`` over ``repeat`` runs."""
    from wim_sim.run import run_scenario
    from wim_sim.scenario import load_scenario

    scenario = load_scenario("paper-8", overrides)
    best = 0.0
    for _ in range(repeat):
        t0 = time.perf_counter()
        run = run_scenario(scenario)
        best = max(best, run.duration_s / (time.perf_counter() - t0))
    return best


def _child_long() -> None:
    """In a fresh process: the 400-axle run; prints its RTF and peak RSS as JSON."""
    value = rtf(LONG_OVERRIDES, 1)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux
    print(json.dumps({"rtf": value, "peak_rss_mb": rss_mb}))


def long_run() -> dict[str, float]:
    """The 400-axle case in a subprocess (so its memory peak is its own)."""
    out = subprocess.run(
        [sys.executable, "-c", "from wim_sim.bench import _child_long; _child_long()"],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def measure(repeat: int) -> dict[str, float]:
    """Every figure of the benchmark (keys of ``GOALS``)."""
    long = long_run()
    return {
        "rtf_model_a_paper8": rtf({"model": "a"}, repeat),
        "rtf_model_a_400_axles": long["rtf"],
        "rtf_model_e_paper8": rtf({"model": "e", "irregularity": None}, repeat),
        "rtf_model_e_flats": rtf(FLATS_OVERRIDES, repeat),
        "peak_rss_mb_400_axles": long["peak_rss_mb"],
    }


def _meets(value: float, goal: tuple[str, float]) -> bool:
    return value >= goal[1] if goal[0] == ">=" else value <= goal[1]


def table(figures: Mapping[str, float]) -> str:
    """The figures as a text table, goals next to them."""
    lines = [f"{'case':40s} {'measured':>10s} {'goal':>8s}  met"]
    for key, (op, goal) in GOALS.items():
        v = figures[key]
        lines.append(
            f"{LABELS[key]:40s} {v:10.1f} {op + format(goal, 'g'):>8s}  "
            f"{'yes' if _meets(v, (op, goal)) else 'NO'}"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="wim-bench speed",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--repeat", type=int, default=2, help="runs per small case (best kept)")
    args = p.parse_args(argv)
    figures = measure(max(1, args.repeat))
    if args.json:
        print(
            json.dumps(
                {
                    **figures,
                    "goals": {k: f"{op}{g:g}" for k, (op, g) in GOALS.items()},
                    "met": {k: _meets(figures[k], g) for k, g in GOALS.items()},
                }
            )
        )
    else:
        print("wim-bench speed: real-time factor = simulated s / wall s, whole chain, 1 kHz")
        print(table(figures))
    return 0
