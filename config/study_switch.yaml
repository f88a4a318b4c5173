# A parameter-switched experiment: PD and PSMC+AAC under section 3.2's 10 N / 2 s
# impulse (the only paper load that drives the PSMC force into its bound U), each
# alone and switched to the other at 1.0 s, in the middle of the pulse. The
# switch is applied in lockstep at exactly sample 1000 (the plant holds until the
# controller has acknowledged it), so every run is repeatable to the last bit.
# The report gives the metrics per segment, before and after the switch.
study:
  name: switch
  title: Switching between PD and PSMC+AAC in the middle of a 10 N impulse
  description: >-
    PD and PSMC+AAC with the paper's gains under the 10 N / 2 s impulse, alone
    and switched from one to the other at 1.0 s; lockstep at 1 kHz, 3 s per run,
    all four runs on one graph.
  params_files: [beam.yaml, plant.yaml]
  mode: lockstep
  rate: 1000.0
  duration: 3.0
  runs:
    - {controller: pd, disturbance: impulse_10n}
    - {controller: psmc_aac, disturbance: impulse_10n}
    - controller: pd
      disturbance: impulse_10n
      name: pd_to_psmc_aac_impulse_10n
      events: [{at: 1.0, set: {controller_type: psmc_aac}}]
    - controller: psmc_aac
      disturbance: impulse_10n
      name: psmc_aac_to_pd_impulse_10n
      events: [{at: 1.0, set: {controller_type: pd}}]
