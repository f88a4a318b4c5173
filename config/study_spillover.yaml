# Spillover, the paper's first open question: the plant has 4 modes, the
# controller models 2. The two sensors also see modes 3 and 4 (observation
# spillover) and the actuators drive them (control spillover). Same matrix
# and gains as the paper study; the table lists all 4 plant modes.
study:
  name: spillover
  title: Spillover - plant with 4 modes, controller with 2
  description: >-
    The paper's matrix on a plant with 4 modes while the controller's model
    (and so alpha^+ and mu^+) has the paper's 2.
  params_files: [beam.yaml, plant.yaml, spillover_4modes.yaml]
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
