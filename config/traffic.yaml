# A day of traffic as fast as possible: 50 trains of random compositions on the
# paper site with the travelling-force vehicle model (a), the fast path.
# Use: wim-pipeline paper-8 --once --trains 50 --params config/traffic.yaml
/**/wim_sim:
  ros__parameters:
    set: ["model=a"]
    seed: 7
    trains: 50
    speedup: 40.0
    traffic:
      vehicles: [1, 3]
      speed_mps: [12.0, 25.0]
      gap_s: [60.0, 600.0]
