# Ideal twin of paper-8: the same train, speed and layout with infinite sensor
# bandwidth, no noise, no bias, an unperturbed track and an exact axle counter.
name: paper-8-ideal
description: ideal twin of paper-8 (infinite bandwidth, no noise, no bias, no perturbation, exact counter)
seed: 1
start_ns: 2026-01-01T00:00:00Z
model: e
track:
  preset: paper
  perturb: null
train:
  preset: paper-8
motion:
  speed_mps: 20.0
  accel_mps2: 0.0
  lead_in_m: 5.0
irregularity: none
sensors:
  layout: one-rail
  rail: left
  n_sleepers: 10
  sample_rate_hz: 1000.0
  load_cell:
    range_n: 100000.0
    bandwidth_hz: null
    zeta: 0.7
    noise: uniform
    noise_pct: 0.0
    bias_pct: 0.0
counter:
  heads: {entry: -10.0, exit: 15.4}
  jitter_s: 0.0
rfid:
  x_m: -20.0
  speed_bias_pct: 0.0
  speed_sigma_pct: 0.0
sim:
  dt_s: auto
  end_margin_m: 5.0
