# No disturbance (h = 0): the beam stays at rest; useful for replay and noise tests.
disturbance_node:
  ros__parameters:
    disturbance:
      type: none
