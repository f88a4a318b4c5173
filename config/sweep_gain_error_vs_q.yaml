# The model error that reaches the control law: a relative gain error of the
# actuators (the beam is driven by (1 + eps_a) v) and of the sensors
# (v_s = (1 + eps_s) alpha q) against the AAC's adaptation gain Q, under the
# paper's 0.5 N / 20 Hz sine. Unlike a stiffness error (study_model_mismatch), these
# scale the loop gain of PD and PSMC alike, and the compensator is the part of
# PSMC+AAC meant to absorb what the model gets wrong. Small Q adapts fast.
sweep:
  name: gain_error_vs_q
  title: PSMC+AAC vs PD over actuator and sensor gain errors and the adaptation gain Q
  description: >-
    The AAC adaptation gain Q (aac.q, every mode) from 1e-4 to 100 against the
    actuator gain error (both patches) from -50 % to +50 %, one panel per
    sensor gain error from -50 % to +50 %, under the paper's 0.5 N / 20 Hz
    sine (4 s runs), paper gains and U = 1, the 100 V amplifier. Ratios below
    1: PSMC+AAC better.
  base:
    disturbance: sine
    duration: 4.0
    rate: 1000.0
    params_files: [beam.yaml, plant.yaml]
  controllers: [pd, psmc_aac]
  axes:
    aac.q: {from: 1.0e-5, to: 100.0, num: 15, scale: log}
    actuator.gain_error: {from: -0.5, to: 0.5, num: 11}
    sensor.gain_error: [-0.5, -0.25, 0.0, 0.25, 0.5]
