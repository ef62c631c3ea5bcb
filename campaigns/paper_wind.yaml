# The paper's wind case (paper §5, Table 1, Figs. 5–6) on the nominal case of paper_nominal.yaml:
# the 99 % wind envelope W(h) of Table 1 (scale 1), blowing towards eight azimuths (0° = down-range,
# 90° = cross-range right), plus the calm reference. The controller knows no wind (docs/model.md §7).
name: paper_wind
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
wind: {scale: 1.0, azimuth_deg: 0.0}
cases:
  - {name: calm, set: {wind.scale: 0.0}}
  - {name: az000, set: {wind.azimuth_deg: 0.0}}
  - {name: az045, set: {wind.azimuth_deg: 45.0}}
  - {name: az090, set: {wind.azimuth_deg: 90.0}}
  - {name: az135, set: {wind.azimuth_deg: 135.0}}
  - {name: az180, set: {wind.azimuth_deg: 180.0}}
  - {name: az225, set: {wind.azimuth_deg: 225.0}}
  - {name: az270, set: {wind.azimuth_deg: 270.0}}
  - {name: az315, set: {wind.azimuth_deg: 315.0}}
