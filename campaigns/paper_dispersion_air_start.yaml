# World (ii) of the re-answer (docs/findings.md): the paper's dispersions (±30 % aerodynamics,
# ±10 % density, the Table 1 wind envelope scaled U(0, 1) and turned U(0°, 360°)) with the
# vehicle trimmed to the *air* at t = 0 (initial.trim_to: air, the default: docs/model.md §3a).
name: paper_dispersion_air_start
description: "paper_dispersion trimmed to the air at t = 0, envelope wind"
seed: 20240601
samples: 10000
sampler: mc
chunk_size: 1024
precision: float64
initial: {trim: true, trim_to: air, alt_m: 50000.0, speed_mps: 7000.0, flight_path_deg: -10.0}
controller: {kind: tlc, zeta: 0.8, omega_n: 50.0, omega_diff: 10.0, feedforward: true,
             reference: differentiator,
             pd_design_q_pa: 200000.0}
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
sim: {duration_s: 18.0, dt_s: 0.002, save_every: 10}
dispersions:
  - {path: aero.cx0, dist: relative, pct: 30}
  - {path: aero.cx_alpha2, dist: relative, pct: 30}
  - {path: aero.cx_beta2, dist: relative, pct: 30}
  - {path: aero.cy_alpha, dist: relative, pct: 30}
  - {path: aero.cz_beta, dist: relative, pct: 30}
  - {path: aero.mx_beta, dist: relative, pct: 30}
  - {path: aero.mx_wx, dist: relative, pct: 30}
  - {path: aero.my_beta, dist: relative, pct: 30}
  - {path: aero.my_wy, dist: relative, pct: 30}
  - {path: aero.mz0, dist: relative, pct: 30}
  - {path: aero.mz_alpha, dist: relative, pct: 30}
  - {path: aero.mz_wz, dist: relative, pct: 30}
  - {path: atmosphere.density_factor, dist: relative, pct: 10}
  - {path: wind.scale, dist: uniform, low: 0.0, high: 1.0}
  - {path: wind.azimuth_deg, dist: uniform, low: 0.0, high: 360.0}
outputs:
  histories: {first: 4, worst: 4, metric: overshoot_pct, save_every: 10}
