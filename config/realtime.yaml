# Live-like run: the simulator paced on the wall clock with its stamps moved to the
# wall clock, the other nodes on the wall clock too (no use_sim_time).
# Use: wim-pipeline paper-8 --once --realtime --params config/realtime.yaml
/**/wim_sim:
  ros__parameters:
    realtime: true
    stamps_from_wall: true
    block_samples: 100
