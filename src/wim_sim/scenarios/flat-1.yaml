# A wheel flat for the wheel-impact chain (docs/interfaces.md, "The impact channels"):
# one loaded Shimmns with a 50 mm flat on its axle 2, right wheel, at 20 m/s over a
# class-6 rail; load cells on both rails and shear bridges in 20 cribs (12 m) of each
# rail, 10 kHz, 1 microstrain per gauge (the wim-bench flats site).
name: flat-1
description: a loaded Shimmns with a 50 mm flat (axle 2, right), two rails, shear bridges
seed: 5
start_ns: 2026-01-01T00:00:00Z
model: e
track:
  preset: paper
  perturb: [0.05, 0.10]
train:
  vehicles:
    - type: shimmns
      id: "31 80 4716 001-5"
      load: loaded
      flats: [{axle: 2, length_m: 0.05, side: right, angle_deg: 60}]
motion:
  speed_mps: 20.0
irregularity: {psd: fra-class-6}
sensors:
  layout: two-rail
  n_sleepers: 10
  sample_rate_hz: 1000.0
  load_cell: {range_n: 100000.0, bandwidth_hz: 20.0, zeta: 0.7, noise: uniform, noise_pct: 1.0}
  impact_bridges: {n_cribs: 20, first_sleeper_x_m: -1.8, inset_m: 0.05, sample_rate_hz: 10000.0,
                   bandwidth_hz: 2000.0, noise_ue: 1.0, range_strain: 0.002}
counter:
  heads: {entry: -10.0, exit: 15.4}
rfid:
  x_m: -20.0
