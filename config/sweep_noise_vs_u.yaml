# Sensor noise against the force bound U. PD's derivative term turns white
# sensor noise into a command Kd/T times larger (the backward difference over
# T = 1 ms), which the beam then feels through the amplifier; PSMC's sliding
# force stays within U whatever the noise. Every point has its own noise seed
# (sensor.noise_seed + point index), shared by its two controllers.
sweep:
  name: noise_vs_u
  title: PSMC+AAC vs PD over sensor noise and the force bound U
  description: >-
    White sensor noise (sensor.noise_std, every sensor) from 1e-4 V to 1 V
    against U (psmc.u, every mode) from 0.05 to 5, under the abstract's 1 N /
    1 s impulse (3 s runs), paper gains, the 100 V amplifier. Ratios below 1:
    PSMC+AAC better.
  base:
    disturbance: impulse
    duration: 3.0
    rate: 1000.0
    params_files: [beam.yaml, plant.yaml]
  controllers: [pd, psmc_aac]
  axes:
    sensor.noise_std: {from: 1.0e-4, to: 1.0, num: 17, scale: log}
    psmc.u: {from: 0.05, to: 5.0, num: 17, scale: log}
