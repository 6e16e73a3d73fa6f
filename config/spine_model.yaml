# Physical model of the Ku & Banerjee electromechanical spine.
# Plain YAML (not ros__parameters): read by the ROS-free core (spine_control.core.params),
# shared by the controller, the analysis tools and the simulated plant.
# Units are SI unless a key names another unit. Values marked ESTIMATE are not printed in
# the paper and were inferred; see README "Estimated parameters".

link_length_m: 0.042            # L, paper Sec. II-B
com_distance_m: 0.02208         # lc, paper Sec. II-B
module_mass_kg: 0.31            # m, paper Sec. II-B
# ESTIMATE: rotational inertia of a module about its COM (the paper's Creo value is not
# printed). Inferred from Eq. (3)/(4) by spine_control.core.dynamics.fit_link_inertia: 1.52e-4
# minimises the worst Eq. (3) cell error (7.2e-5 kg m^2; no value reaches the printed digits,
# +/-5e-5) and gives Eq. (4) within 0.02 pp. Values in [1.38e-4, 1.579e-4] meet 1e-4 / 0.05 pp.
link_inertia_kgm2: 1.52e-4
gravity_mps2: 9.81

# Module 6 (the top I-core, carried by joint 6 which is held at 0).
top_core_mass_kg: 0.04          # ESTIMATE: 1.9 kg total spine weight minus six modules' worth
top_core_com_distance_m: 0.01   # ESTIMATE
top_core_inertia_kgm2: 1.0e-5   # ESTIMATE

joint_range_deg: 4.5            # mechanical range of each pin, +/- from straight
current_limit_a: 3.0            # coil current limit (paper Sec. II-D)
torque_limit_nm: 1.5            # actuator torque limit (paper Sec. II-D)

# Table I: extension springs between modules, as equivalent torsion springs at joints 1..5.
springs:
  spring_1_rate_lbs_per_in: 14.2
  spring_2_rate_lbs_per_in: 4.69
  spring_1_count: [1, 1, 0, 0, 0]
  spring_2_count: [2, 1, 3, 2, 1]
  # ESTIMATE: effective lever arm r of the springs about the pin, k_t = k_lin * r^2, chosen so
  # one 4.69 lbs/in spring gives Table I's 0.0306 Nm/deg. null = derive it from Table I.
  lever_arm_m: null

pin_damping_nms_per_rad: 0.002  # ESTIMATE: viscous damping of each pin (plant only)
