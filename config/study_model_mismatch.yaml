# Model mismatch: the controller's own beam model is 10 % stiffer than the
# plant (beam.youngs_modulus 1.1 x 193 GPa in controller_node only), so the
# controller believes f_i is sqrt(1.1) = 4.9 % higher. Same matrix as the
# paper study. Note: PD and PSMC+AAC use only alpha and mu of their model
# (q = alpha^+ v_s, v_a = mu^+ u); with mass-normalised modes neither depends
# on E_b, so this mismatch leaves the closed loop unchanged. The report says
# so from the numbers (alpha, mu and omega compared between the two models).
study:
  name: model_mismatch
  title: Controller model with a 10 % stiffness error
  description: >-
    The paper's matrix with controller_node's beam Young's modulus 10 % above
    the plant's (212.3 GPa vs 193 GPa).
  params_files: [beam.yaml, plant.yaml, mismatch_stiffness.yaml]
  mode: lockstep
  rate: 1000.0
  duration: 3.0
  claims: paper                  # judge the paper's two claims (PSMC+AAC vs PD)
  runs:
    - {controller: 'off', disturbance: impulse}
    - {controller: pd, disturbance: impulse}
    - {controller: psmc_aac, disturbance: impulse}
    - {controller: 'off', disturbance: sine}
    - {controller: pd, disturbance: sine}
    - {controller: psmc_aac, disturbance: sine}
