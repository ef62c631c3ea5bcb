name: paper_dispersion_worst_case
description: "\xB130 % aerodynamic coefficients (independent), \xB110 % density, random\
  \ wind"
environment:
  aerodynamics: true
  gravity: true
  wind: true
sim:
  duration_s: 18.0
  dt_s: 0.001
  save_every: 10
vehicle:
  mass_kg: 900.0
  moving_mass_kg: 100.0
  inertia_x_kgm2: 150.0
  inertia_y_kgm2: 600.0
  inertia_z_kgm2: 600.0
  moving_mass_inertia_kgm2: 0.0
  length_m: 3.4
  ref_area_m2: 1.1309733552923256
  track_x_m: 0.0
aero:
  cx0: 0.08
  cx_alpha2: 0.91
  cx_beta2: 0.91
  cy0: 0.0
  cy_alpha: 1.94
  cz0: 0.0
  cz_beta: -1.94
  mx0: 0.0
  mx_beta: -0.01
  mx_wx: -0.01
  mx_wy: 0.0
  my_beta: -0.078
  my_wy: -0.12
  my_betadot: 0.0
  mz0: 0.006807
  mz_alpha: -0.078
  mz_wz: -0.12
  mz_alphadot: 0.0
atmosphere:
  density_factor: 1.0
wind:
  scale: 0.0
  azimuth_deg: 0.0
actuator:
  omega_a: 300.0
  zeta_a: 0.7
  rate_max_mps: 2.0
  r_max_m: 0.5
  r_stop_m: 0.55
  ideal: false
  smooth: false
initial:
  alt_m: 50000.0
  speed_mps: 7000.0
  flight_path_deg: -10.0
  heading_deg: 0.0
  x_m: 0.0
  z_m: 0.0
  pitch_deg: 0.0
  yaw_deg: 0.0
  roll_deg: 0.0
  alpha_offset_deg: 0.0
  wx_dps: 0.0
  wy_dps: 0.0
  wz_dps: 0.0
  mass_y_m: 0.0
  mass_z_m: 0.0
  mass_vy_mps: 0.0
  mass_vz_mps: 0.0
  trim: true
mass_command:
  y:
    offset_m: 0.0
    step_m: 0.0
    step_time_s: 0.0
    amplitude_m: 0.0
    frequency_hz: 0.0
    phase_deg: 0.0
  z:
    offset_m: 0.0
    step_m: 0.0
    step_time_s: 0.0
    amplitude_m: 0.0
    frequency_hz: 0.0
    phase_deg: 0.0
controller:
  zeta: 0.8
  omega_n: 50.0
  omega_diff: 10.0
  omega_n_final: 50.0
  omega_n_tau_s: 1.0
  pd_design_q_pa: 200000.0
  dob_omega: 20.0
  tvb_q_ref_pa: 2000000.0
  omega_n_min: 10.0
  kind: tlc
  feedforward: true
  reference: differentiator
  bandwidth: dynamic_pressure
command:
  final_deg: 40.0
  rate_dps: 40.0
  step_times_s:
  - 0.0
  step_values_deg:
  - 40.0
  shaping_omega: 5.0
  shaping_zeta: 1.0
  time_s: 0.0
  trigger_q_pa: 200000.0
  trigger_alt_m: 30000.0
  profile: ramp
  shaped: true
  trigger: dynamic_pressure
cases:
- name: worst_case
  description: worst overshoot_pct found by marv worst-case
  set:
    aero.cx0: 0.10400000000000001
    aero.cx_alpha2: 1.183
    aero.cx_beta2: 0.637
    aero.cy_alpha: 1.3579999999999999
    aero.cz_beta: -1.3579999999999999
    aero.mx_beta: -0.013000000000000001
    aero.mx_wx: -0.006999999999999999
    aero.my_beta: -0.07203457601276064
    aero.my_wy: -0.08399999999999999
    aero.mz0: 0.0047649
    aero.mz_alpha: -0.1014
    aero.mz_wz: -0.08399999999999999
    atmosphere.density_factor: 0.9
    wind.scale: 1.0
    wind.azimuth_deg: 92.56365516019554
