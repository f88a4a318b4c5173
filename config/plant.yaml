# plant_node's own loop: the paper's loop at 1 kHz, stepped in lockstep
# (simulated time on /clock, the plant advances only when the controller and
# the disturbance answered). controller_node must run at the same rate.
plant_node:
  ros__parameters:
    sample_rate: 1000.0           # Hz
    mode: lockstep                # or realtime (wall-clock timer, zero-order hold)
controller_node:
  ros__parameters:
    sample_rate: 1000.0           # Hz, must equal plant_node's
