# Paper scenario 1: no feedback (open loop), v_a = 0.
controller_node:
  ros__parameters:
    controller_type: 'off'
