# The impulse as section 3.2 of the paper states it: 10 N for 2 s (the
# abstract says 1 N for 1 s, which study_paper.yaml uses). Ten times the force
# drives the PSMC sliding force into its bound U = 1, which the 1 N impulse
# never reaches, so this is where PSMC+AAC and PD can differ.
# Duration 4 s: the pulse ends at 2 s, then 2 s of decay as in the paper study.
study:
  name: impulse_10n
  title: PSMC+AAC vs PD vs open loop under the 10 N / 2 s impulse (paper section 3.2)
  description: >-
    The paper's three scenarios under the section 3.2 impulse reading
    (10 N peak, 2 s width), paper gains, two modes.
  params_files: [beam.yaml, plant.yaml]
  mode: lockstep
  rate: 1000.0
  duration: 4.0
  claims: paper                  # judge the paper's two claims (PSMC+AAC vs PD)
  runs:
    - {controller: 'off', disturbance: impulse_10n}
    - {controller: pd, disturbance: impulse_10n}
    - {controller: psmc_aac, disturbance: impulse_10n}
