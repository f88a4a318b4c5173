# Unmodelled modes: the plant has more modes than the controller's own model
# (2, the paper's), so the estimate q_hat = alpha_c^+ v_s mixes the higher
# modes into modes 1 and 2 and the actuation drives them (study_spillover).
# Against the AAC adaptation gain Q, under the paper's 0.5 N / 20 Hz sine.
sweep:
  name: spillover_vs_q
  title: PSMC+AAC vs PD over unmodelled plant modes and the adaptation gain Q
  description: >-
    The plant's number of modes (plant_node:beam.num_modes, 2 to 6; the
    controllers keep the paper's 2-mode model) against the AAC adaptation gain
    Q (aac.q, every mode) from 1e-5 to 100, under the paper's 0.5 N / 20 Hz
    sine (4 s runs), paper gains and U = 1, the 100 V amplifier. Ratios below
    1: PSMC+AAC better.
  base:
    disturbance: sine
    duration: 4.0
    rate: 1000.0
    params_files: [beam.yaml, plant.yaml]
  controllers: [pd, psmc_aac]
  axes:
    aac.q: {from: 1.0e-5, to: 100.0, num: 22, scale: log}
    plant_node:beam.num_modes: [2, 3, 4, 5, 6]
