# The paper's impulse as the abstract and section 3 state it: a rectangular
# pulse of 1 N for 1 s (preset "impulse", the default reading).
disturbance_node:
  ros__parameters:
    disturbance:
      type: impulse
      impulse:
        peak: 1.0                 # N
        width: 1.0                # s
        start: 0.0                # s
