# The paper's comparison (section 3): open loop, PD and PSMC+AAC, each under
# the 1 N / 1 s impulse and the 0.5 N / 20 Hz sine, through the ROS 2 graph in
# lockstep at 1 kHz. Schema: smartbeam_ros/study/spec.py (module docstring).
#
# Duration 3 s per run (3000 lockstep steps): the impulse ends at 1 s and the
# closed loops settle within 0.1 s after it (2 % band); 2 s of free decay
# still show the open loop ringing (zeta = 0.25 %, decay time constant 5.2 s).
# The sine covers 60 periods, the steady-state amplitude uses the last 5.
# Six runs of 3 s keep the whole study under 2 minutes on a 2-core machine.
study:
  name: paper
  title: PSMC+AAC vs PD vs open loop on the paper's smart beam
  description: >-
    The paper's three scenarios (open loop, PD, PSMC+AAC) under its two
    disturbances (1 N / 1 s impulse, 0.5 N / 20 Hz sine), paper gains,
    two modes in the plant and in the controller.
  params_files: [beam.yaml, plant.yaml]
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
