# The paper's smart beam (Table 1), its two piezo patches (Table 2) and the
# disturbance load shape (Eq. 39), for every node ("/**"): plant_node and
# controller_node each build their own model from these values.
# Every value here equals the spec default in smartbeam_ros.model.MODEL_PARAMS
# (test/test_study.py checks it against the paper's numbers).
# Values marked "project" are not in the paper: see docs/architecture.md and
# the design notes (model.md) for why they were chosen.
/**:
  ros__parameters:
    beam:
      length: 0.3                 # l_b, m (Table 1)
      width: 0.03                 # w_b, m (Table 1)
      thickness: 0.0005           # t_b, m (Table 1: 0.5e-3)
      density: 8030.0             # rho_b, kg/m^3 (Table 1)
      youngs_modulus: 193.0e+9    # E_b, Pa (Table 1)
      boundary_condition: simply_supported   # section 3, Figure 3
      num_modes: 2                # N, the paper models the first two modes
      mass_normalized: true       # project: the coordinates the paper's gains are read in
      damping_model: coefficients
      damping_coefficients: [0.0068, 0.028]  # c_1, c_2, N s/m (Table 1, "00068" read as 0.0068)
      damping_ratios: [0.0025]    # only used with damping_model: ratios
      default_damping_ratio: 0.0025          # project: modes above 2 (no c_i given)
    piezo:
      centers: [0.09, 0.21]       # 0.3 l_b and 0.7 l_b, m (Table 2)
      length: 0.075               # l_p, m (Table 2)
      width: 0.025                # w_p, m (Table 2)
      thickness: 0.00035          # t_p, m (Table 2: 0.35e-3)
      youngs_modulus: 68.0e+9     # E_p, Pa (Table 2)
      d31: -190.0e-12             # project: PZT-5A data sheet, m/V
      relative_permittivity: 1800.0          # project: PZT-5A eps33^T / eps0
      bonding: ideal              # project: ideal bonding (paper-faithful; overstates actuation)
      roles: [pair]               # collocated actuator/sensor pairs, N_a = N_s = 2
    load:
      distribution: linear        # f(x, t) = h(t) y0 x / l_b (Eq. 39)
      y0: 1.0                     # Eq. 39
      point_position: 0.15        # only used with distribution: point
