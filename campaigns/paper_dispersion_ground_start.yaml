# World (i) of the re-answer (docs/findings.md): the paper's dispersion campaign as it was run
# until 2026-12-16 — the vehicle's attitude trimmed to the *inertial* velocity at t = 0
# (initial.trim_to: ground). In wind that start is a step gust of |w(50 km)| ≤ 120 m/s: up to
# ≈ 1° of sideslip against the air at the altitude where the mass has the least roll authority
# (docs/model.md §3a). Kept to measure what that choice did to the verdict.
name: paper_dispersion_ground_start
description: "paper_dispersion with the start trimmed to the ground velocity (a step gust at t = 0)"
seed: 20240601
samples: 10000
sampler: mc
chunk_size: 1024
precision: float64
initial: {trim: true, trim_to: ground, alt_m: 50000.0, speed_mps: 7000.0, flight_path_deg: -10.0}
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
