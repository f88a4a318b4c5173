# controller_node's own model: beam Young's modulus 10 % above the plant's
# (1.1 x 193 GPa). Used by study_model_mismatch.yaml, after beam.yaml.
controller_node:
  ros__parameters:
    beam:
      youngs_modulus: 212.3e+9    # Pa, 1.1 x 193e9
