# Paper scenario 3 (section 3.2): proxy-based sliding mode control with the
# adaptive approximation compensator, u = xi_hat + U sat(f*/U) (Eq. 21).
# One value applies to every mode (Lambda = 20 I, ...).
controller_node:
  ros__parameters:
    controller_type: psmc_aac
    psmc:
      kchi: [400.0]               # K_chi = Kp = 400 I_2
      kd: [100.0]                 # Kd = 100 I_2
      lambda: [20.0]              # Lambda = 20 I_2
      lambda_convention: time_constant   # project reading: sigma = e + Lambda edot, as written (Eq. 13)
      u: [1.0]                    # U = I_2
    aac:
      enabled: true
      q: [75.0]                   # Q = 75 I
      beta: 15                    # 15 Chebyshev polynomials
    psmc_aac:
      compensator_placement: outside     # Eq. 21: the compensator is added outside the saturation
