# The seed's benchmark (Table 3 conditions) as docs/estimator.md defines it:
# two Shimmns wagons (axle loads 22, 22, 21, 21 | 9.5, 13, 16.5, 17 t) at 20 m/s over
# 10 load cells (one rail) with a 20 Hz, zeta 0.7 second-order G(s), 100 kN range,
# 1 kHz, uniform noise in +-5 % of range, bias 0.2 % of range with random sign per
# channel, every beam and sleeper parameter of the "true" track perturbed by 5-10 %.
name: paper-8
description: seed Table 3 benchmark, disturbed (20 m/s, 20 Hz, noise 5 %, bias 0.2 %, perturbation 5-10 %)
seed: 1
start_ns: 2026-01-01T00:00:00Z
model: e
track:
  preset: paper
  perturb: [0.05, 0.10]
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
    bandwidth_hz: 20.0
    zeta: 0.7
    noise: uniform
    noise_pct: 5.0
    bias_pct: 0.2
counter:
  heads: {entry: -10.0, exit: 15.4}
  jitter_s: 1.0e-4
rfid:
  x_m: -20.0
  speed_bias_pct: 0.0
  speed_sigma_pct: 0.0
sim:
  dt_s: auto
  end_margin_m: 5.0
