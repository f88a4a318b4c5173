# The paper's impulse as section 3.2 states it: 10 N for 2 s (preset "impulse_10n").
disturbance_node:
  ros__parameters:
    disturbance:
      type: impulse
      impulse:
        peak: 10.0                # N
        width: 2.0                # s
        start: 0.0                # s
