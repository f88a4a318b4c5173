# PD clipped by the amplifier against PSMC+AAC: the plant's amplifier limit
# (amplifier.voltage_limit, applied to both controllers' commands) against the
# height of the section 3.2 impulse (2 s wide). PD's command grows with the
# error and is clipped by the amplifier; PSMC's sliding force is bounded by U
# (paper U = 1), so it asks for less voltage in the first place.
sweep:
  name: voltage_limit_vs_amplitude
  title: PD clipped by the amplifier vs PSMC+AAC over the voltage limit and the impulse height
  description: >-
    The amplifier's voltage limit from 5 V to 400 V against the impulse height
    from 0.5 N to 20 N (2 s wide, 4 s runs), paper gains and U = 1. Ratios
    below 1: PSMC+AAC better.
  base:
    disturbance: impulse_10n
    duration: 4.0
    rate: 1000.0
    params_files: [beam.yaml, plant.yaml]
  controllers: [pd, psmc_aac]
  axes:
    amplifier.voltage_limit: {from: 5.0, to: 400.0, num: 20, scale: log}
    disturbance.impulse.peak: {from: 0.5, to: 20.0, num: 20, scale: log}
