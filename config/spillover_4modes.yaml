# The plant keeps 4 modes (f_3 = 111 Hz, f_4 = 198 Hz, zeta = 0.25 % from
# beam.default_damping_ratio), the controller still models 2 (beam.yaml).
# Used by study_spillover.yaml, after beam.yaml.
plant_node:
  ros__parameters:
    beam:
      num_modes: 4
