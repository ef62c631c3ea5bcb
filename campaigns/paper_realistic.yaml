# World (iv) of the re-answer (docs/findings.md): world (iii) plus continuous Dryden turbulence
# (docs/model.md §3d), MIL-F-8785C forms with L = 1750 ft, σ from MIL-HDBK-1797's high-altitude
# table at the *severe* level (probability of exceedance 10⁻⁵). The table ends at 80 000 ft
# (24 km), where severe is 5.1 ft/s (1.55 m/s) and light and moderate are 0; above it the
# 80 000 ft value is held: the standard says little at re-entry altitudes, so this is severe
# turbulence by the standard's last word, and campaigns/paper_realistic_strong_turbulence.yaml
# measures a stronger custom intensity.
name: paper_realistic
description: "air start, layered wind and density, gust, entry state, severe Dryden turbulence"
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
wind: {model: layered, scale: 1.0, correlation_length_m: 5000.0, direction_std_deg: 30.0,
       knot_spacing_m: 1000.0}
atmosphere: {model: layered, layered_std: 0.02, correlation_length_m: 5000.0}
gust: {shape: pulse, amplitude_mps: 15.0, length_m: 500.0, onset: altitude,
       onset_alt_m: 40000.0, azimuth_deg: 90.0, elevation_deg: 0.0}
turbulence: {intensity: severe, scale: 1.0, length_m: 533.4, tick_s: 0.004}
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
  - {path: wind.azimuth_deg, dist: uniform, low: 0.0, high: 360.0}
  # the drawn air: the layered profile's vertical correlation length (its knots come from the
  # sample's key), a discrete 1 − cosine gust met somewhere between 30 and 48 km
  - {path: wind.correlation_length_m, dist: uniform, low: 2000.0, high: 10000.0}
  - {path: gust.amplitude_mps, dist: uniform, low: 0.0, high: 30.0}
  - {path: gust.length_m, dist: uniform, low: 150.0, high: 1500.0}
  - {path: gust.onset_alt_m, dist: uniform, low: 30000.0, high: 48000.0}
  - {path: gust.azimuth_deg, dist: uniform, low: 0.0, high: 360.0}
  - {path: gust.elevation_deg, dist: uniform, low: -30.0, high: 30.0}
  # the entry state (ours, stated: a navigated entry, 1σ 300 m, 20 m/s, 0.1°, 0.5°; residual
  # body rates 1σ 0.5 °/s after the despin), all truncated at 3σ
  - {path: initial.alt_m, dist: normal, mean: 50000.0, std: 300.0, truncate: 3}
  - {path: initial.speed_mps, dist: normal, mean: 7000.0, std: 20.0, truncate: 3}
  - {path: initial.flight_path_deg, dist: normal, mean: -10.0, std: 0.1, truncate: 3}
  - {path: initial.heading_deg, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
  - {path: initial.wx_dps, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
  - {path: initial.wy_dps, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
  - {path: initial.wz_dps, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
outputs:
  histories: {first: 4, worst: 4, metric: overshoot_pct, save_every: 10}
