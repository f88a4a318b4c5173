# The paper's harmonic disturbance: 0.5 N at 20 Hz, between f_1 = 12.35 Hz and
# f_2 = 49.4 Hz (preset "sine").
disturbance_node:
  ros__parameters:
    disturbance:
      type: sine
      sine:
        amplitude: 0.5            # N
        frequency: 20.0           # Hz
        start: 0.0                # s
        phase: 0.0                # rad
