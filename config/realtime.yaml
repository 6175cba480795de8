# Live-like run: the simulator paced on the wall clock, stamps on the wall clock,
# the other nodes on the wall clock too (no use_sim_time).
# Use: wim-pipeline paper-8 --once --realtime --params config/realtime.yaml
/**/wim_sim:
  ros__parameters:
    realtime: true
    stamps_from_wall: true
    set: ["sim.end_margin_m=15.0"]   # record past the estimator's end of passage
