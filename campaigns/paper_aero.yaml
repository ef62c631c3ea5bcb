# The paper's ±30 % aerodynamic and ±10 % density cases (paper §5, Figs. 7–8) on the nominal case
# of paper_nominal.yaml. The paper does not say how it varied the coefficients; here:
#  * the four corners with every (non-zero) coefficient scaled by one factor 0.7 or 1.3 and the
#    density by 0.9 or 1.1 (one factor keeps the trim angle: docs/model.md §4);
#  * each of a few coefficients alone at ×0.7 and ×1.3;
#  * two independent pairs that move the trim (m_z0 and m_z^α at opposite corners).
# Each case changes the plant only: the controller keeps the nominal model (docs/model.md §7).
name: paper_aero
initial: {trim: true, alt_m: 50000.0, speed_mps: 7000.0, flight_path_deg: -10.0}
controller: {kind: tlc, zeta: 0.8, omega_n: 50.0, omega_diff: 10.0, feedforward: true,
             reference: differentiator,
             pd_design_q_pa: 200000.0}  # the PD baseline is designed at the command's q
command:
  profile: ramp
  final_deg: 40.0
  rate_dps: 40.0
  shaped: true
  shaping_omega: 5.0
  shaping_zeta: 1.0
  trigger: dynamic_pressure
  trigger_q_pa: 200000.0
actuator: {omega_a: 300.0, zeta_a: 0.7, rate_max_mps: 2.0, r_max_m: 0.5, r_stop_m: 0.55}
sim: {duration_s: 18.0, dt_s: 0.001, save_every: 10}
cases:
  - name: nominal
    description: "no dispersion"
    set: {}
  - name: all_aero_x0.7_rho_x0.9
    description: "every aerodynamic coefficient x0.7, density x0.9"
    set: {aero.cx0: 0.056, aero.cx_alpha2: 0.637, aero.cx_beta2: 0.637, aero.cy_alpha: 1.358, aero.cz_beta: -1.358, aero.mx_beta: -0.007, aero.mx_wx: -0.007, aero.my_beta: -0.0546, aero.my_wy: -0.084, aero.mz0: 0.0047649, aero.mz_alpha: -0.0546, aero.mz_wz: -0.084, atmosphere.density_factor: 0.9}
  - name: all_aero_x0.7_rho_x1.1
    description: "every aerodynamic coefficient x0.7, density x1.1"
    set: {aero.cx0: 0.056, aero.cx_alpha2: 0.637, aero.cx_beta2: 0.637, aero.cy_alpha: 1.358, aero.cz_beta: -1.358, aero.mx_beta: -0.007, aero.mx_wx: -0.007, aero.my_beta: -0.0546, aero.my_wy: -0.084, aero.mz0: 0.0047649, aero.mz_alpha: -0.0546, aero.mz_wz: -0.084, atmosphere.density_factor: 1.1}
  - name: all_aero_x1.3_rho_x0.9
    description: "every aerodynamic coefficient x1.3, density x0.9"
    set: {aero.cx0: 0.104, aero.cx_alpha2: 1.183, aero.cx_beta2: 1.183, aero.cy_alpha: 2.522, aero.cz_beta: -2.522, aero.mx_beta: -0.013, aero.mx_wx: -0.013, aero.my_beta: -0.1014, aero.my_wy: -0.156, aero.mz0: 0.0088491, aero.mz_alpha: -0.1014, aero.mz_wz: -0.156, atmosphere.density_factor: 0.9}
  - name: all_aero_x1.3_rho_x1.1
    description: "every aerodynamic coefficient x1.3, density x1.1"
    set: {aero.cx0: 0.104, aero.cx_alpha2: 1.183, aero.cx_beta2: 1.183, aero.cy_alpha: 2.522, aero.cz_beta: -2.522, aero.mx_beta: -0.013, aero.mx_wx: -0.013, aero.my_beta: -0.1014, aero.my_wy: -0.156, aero.mz0: 0.0088491, aero.mz_alpha: -0.1014, aero.mz_wz: -0.156, atmosphere.density_factor: 1.1}
  - name: cy_alpha_x0.7
    description: "aero.cy_alpha x0.7 alone (density nominal)"
    set: {aero.cy_alpha: 1.358}
  - name: cy_alpha_x1.3
    description: "aero.cy_alpha x1.3 alone (density nominal)"
    set: {aero.cy_alpha: 2.522}
  - name: mz_alpha_x0.7
    description: "aero.mz_alpha x0.7 alone (density nominal)"
    set: {aero.mz_alpha: -0.0546}
  - name: mz_alpha_x1.3
    description: "aero.mz_alpha x1.3 alone (density nominal)"
    set: {aero.mz_alpha: -0.1014}
  - name: mz0_x0.7
    description: "aero.mz0 x0.7 alone (density nominal)"
    set: {aero.mz0: 0.0047649}
  - name: mz0_x1.3
    description: "aero.mz0 x1.3 alone (density nominal)"
    set: {aero.mz0: 0.0088491}
  - name: mx_beta_x0.7
    description: "aero.mx_beta x0.7 alone (density nominal)"
    set: {aero.mx_beta: -0.007}
  - name: mx_beta_x1.3
    description: "aero.mx_beta x1.3 alone (density nominal)"
    set: {aero.mx_beta: -0.013}
  - name: mx_wx_x0.7
    description: "aero.mx_wx x0.7 alone (density nominal)"
    set: {aero.mx_wx: -0.007}
  - name: mx_wx_x1.3
    description: "aero.mx_wx x1.3 alone (density nominal)"
    set: {aero.mx_wx: -0.013}
  - name: cx0_x0.7
    description: "aero.cx0 x0.7 alone (density nominal)"
    set: {aero.cx0: 0.056}
  - name: cx0_x1.3
    description: "aero.cx0 x1.3 alone (density nominal)"
    set: {aero.cx0: 0.104}
  - name: mz0_x1.3_mz_alpha_x0.7_rho_x0.9
    description: "trim moved to 8.7 deg (independent dispersion), low density"
    set: {aero.mz0: 0.0088491, aero.mz_alpha: -0.0546, atmosphere.density_factor: 0.9}
  - name: mz0_x0.7_mz_alpha_x1.3_rho_x0.9
    description: "trim moved to 2.7 deg (independent dispersion), low density"
    set: {aero.mz0: 0.0047649, aero.mz_alpha: -0.1014, atmosphere.density_factor: 0.9}
