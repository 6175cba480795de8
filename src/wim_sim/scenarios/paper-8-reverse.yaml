# A reversing train: the seed benchmark train (paper-8) brakes to a stand over the load cells and backs out.
# two Shimmns wagons (axle loads 22, 22, 21, 21 | 9.5, 13, 16.5, 17 t) at 20 m/s over
# 10 load cells (one rail) with a 20 Hz, zeta 0.7 second-order G(s), 100 kN range,
# 1 kHz, uniform noise in +-5 % of range, bias 0.2 % of range with random sign per
# channel, every beam and sleeper parameter of the "true" track perturbed by 5-10 %.
name: paper-8-reverse
description: paper-8 braking from 8 m/s to a stand with wagon-2 on the cells (front at 16 m), 20 s, then backing out at 0.3 m/s^2 (a reversing train)
seed: 1
start_ns: 2026-01-01T00:00:00Z
model: e
track:
  preset: paper
  perturb: [0.05, 0.10]
train:
  preset: paper-8
motion:
  speed_mps: 8.0
  accel_mps2: -0.78
  stop_s: 20.0
  restart_accel_mps2: -0.3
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
