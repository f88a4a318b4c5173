# Where the compensator pays off: the AAC adaptation gain Q against the
# frequency of a persistent sine (0.5 N). The compensator xi_hat = W^T phi(t)
# learns, window by window (aac.horizon = 1 s, 15 Chebyshev terms), what the
# PD-like part leaves; its update W += Q^-1 phi (e(k) - e(k-1)) has no T
# factor, so at the paper's Q = 75 it hardly moves (README, Results). Small Q
# makes it learn within a window; too small makes the loop ring.
sweep:
  name: sine_frequency_vs_q
  title: PSMC+AAC vs PD over the adaptation gain Q and the sine frequency
  description: >-
    The AAC adaptation gain Q (aac.q, every mode) from 1e-5 to 100 against the
    frequency of a 0.5 N sine from 0.5 Hz to 40 Hz (4 s runs; the first mode
    is at 12.4 Hz, the second at 49 Hz), paper gains and U = 1, the 100 V
    amplifier. Ratios below 1: PSMC+AAC better.
  base:
    disturbance: sine
    duration: 4.0
    rate: 1000.0
    params_files: [beam.yaml, plant.yaml]
  controllers: [pd, psmc_aac]
  axes:
    disturbance.sine.frequency: {from: 0.5, to: 40.0, num: 25, scale: log}
    aac.q: {from: 1.0e-5, to: 100.0, num: 22, scale: log}
