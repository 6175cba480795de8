# Example parameters of the three WIM nodes: every parameter, at its default except
# filter.notch_hz (default: none).
# Use: wim-pipeline paper-8 --once --params config/wim.yaml
#  or: wim-estimator-node --ros-args --params-file config/wim.yaml
# "/**/" matches the node in any namespace (two sites: -r __ns:=/site_a, /site_b).
/**/wim_sim:
  ros__parameters:
    scenario: paper-8          # shipped name or YAML path
    set: [""]                  # scenario overrides "dotted.path=value"
    seed: -1                   # -1: the scenario's own seed
    block_samples: 100         # samples per channel per block (0.1 s at 1 kHz)
    strain_block_s: 0.1        # seconds per block of the impact channels (wim/rail_strain/raw)
    realtime: false            # false: publish /clock, run `speedup` x real time
    speedup: 20.0              # 0: as fast as possible
    skip_gaps: true
    stamps_from_wall: true     # realtime only
    trains: 1                  # > 1: a day of traffic (wim_sim.traffic); 0: endless
    traffic:
      vehicles: [1, 4]
      speed_mps: [10.0, 25.0]
      gap_s: [30.0, 300.0]
      vehicle_types: [shimmns, passenger_coach]
    wait_for_subscribers:
      raw_blocks: 1
      axle_counter: 2          # conditioning (tare) + estimator
      train_info: 1
      truth: 0
      rail_strain: 0           # 1: the estimator, at a site with shear bridges
      timeout_s: 30.0
      settle_s: 0.5
    tail_s: 3.0
    exit_when_done: true
    diagnostics_period_s: 1.0

/**/wim_conditioning:
  ros__parameters:
    filter:
      lowpass_hz: 0.0          # 0: no low-pass; the estimator's basis applies the same
      lowpass_order: 4
      notch_hz: [50.0]         # example (the default is none): mains hum
      notch_q: 30.0
    tare:
      enabled: true
      tau_s: 30.0
      margin_s: 0.5
    # calibration: {gains: [1.0, ...], offsets: [0.0, ...]}  one per channel, site order
    health:
      stuck_samples: 200
      saturation_fraction: 1.0
      hold_s: 2.0
    mask_bad_channels: false
    wait_for_subscribers: 1    # hold the conditioned blocks until the estimator subscribes
    wait_for_subscribers_timeout_s: 30.0
    diagnostics_period_s: 1.0

/**/wim_estimator:
  ros__parameters:
    mode: best                 # or "paper" (seed eq. 10)
    site_fit: true             # best: fit the sleepers' support stiffnesses per passage
    site_learning: true        # best: start each site fit from what earlier trains found
    site_state_file: ""        # keep the learnt stiffnesses in this JSON file ("": memory)
    journal_file: auto         # passages in progress on disk ("auto": $WIM_STATE_DIR; "": off)
    passage:
      influence_m: 4.0
      margin_s: 0.25
      pre_roll_s: 0.5
      timeout_s: 10.0
      max_stop_s: 300.0        # how long a train standing between the heads is waited for
      data_wait_s: 2.0
    alarms:
      axle_load_t: 22.5
      wagon_gross_t: 90.0
      bogie_ratio: 3.0
      axle_ratio: 1.5
      lateral_ratio: 1.25
      warn_fraction: 0.95
      uncertainty_k: 4.0       # an ERROR only when value - k * std exceeds the limit
    flat_alarms:               # wheel_flat (docs/interfaces.md): warn / error above these
      peak_warn_n: 356000.0    # 80 kips: the US regulator's shop limit
      peak_error_n: 400000.0   # 90 kips: out of service
      length_warn_m: 0.040
      length_error_m: 0.060    # the Swedish infrastructure manager's removal limit
      ratio_warn: 2.0
      ratio_error: 3.0
    strain:
      max_hold_s: 120.0        # impact channels held at most (40 bridges, 10 kHz: 192 MB)
      wait_s: 2.0              # a closed passage waits this long (wall) for its strain
    basis_cache: ""            # "": the core's default cache directory
    poll_with_clock: true
    poll_period_s: 0.05
    diagnostics_period_s: 1.0
