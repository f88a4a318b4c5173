# Paper scenario 2 (section 3.2): PD, u = Kp e + Kd edot per mode, in the
# mass-normalised modal coordinates. One value applies to every mode (Kp = 400 I).
controller_node:
  ros__parameters:
    controller_type: pd
    pd:
      kp: [400.0]                 # Kp = 400 I_2
      kd: [100.0]                 # Kd = 100 I_2
