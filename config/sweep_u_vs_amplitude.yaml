# Where does the PSMC force bound pay off? The sliding force bound U (psmc.u,
# one value for both modes) against the height of the section 3.2 impulse
# (2 s wide), PD and PSMC+AAC at the paper's gains, the plant's amplifier at
# its 100 V default. At the paper's U = 1 the 10 N impulse saturates the PSMC
# force in 5 % of the samples; smaller U saturates earlier and harder.
sweep:
  name: u_vs_amplitude
  title: PSMC+AAC vs PD over the force bound U and the impulse height
  description: >-
    U (psmc.u, every mode) from 0.05 to 5 against the impulse height from 0.5 N
    to 20 N (2 s wide, 4 s runs), paper gains, the 100 V amplifier limit of the
    plant. Ratios below 1: PSMC+AAC better.
  base:
    disturbance: impulse_10n
    duration: 4.0
    rate: 1000.0
    params_files: [beam.yaml, plant.yaml]
  controllers: [pd, psmc_aac]
  axes:
    psmc.u: {from: 0.05, to: 5.0, num: 25, scale: log}
    disturbance.impulse.peak: {from: 0.5, to: 20.0, num: 20, scale: log}
