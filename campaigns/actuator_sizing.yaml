# Actuator sizing (DESIGN §6b, docs/model.md §6b): P(failure) over the drive's rate limit
# ṙ_max × force limit F_max × servo bandwidth ω_a, each cell carrying Monte-Carlo repeats of the
# main job's world and dispersions (campaigns/paper_dispersion.yaml: the realistic world iv-c;
# everything but the actuator is copied from it). The power limit is off (+∞) here: a cell's
# peak_mass_power_w says what power its drive needed.
#
# Grid: actuator.rate_max_mps 0.5/1/2/4 m/s (2 m/s is our default, not the paper's) ×
# actuator.force_max_n 2/5/20 kN and off (1e9 N) × actuator.omega_a 150/300 rad/s. A cell's
# repeats are samples i ≡ cell (mod 32) (sampling.py: the grid sampler): 32 runs per cell.
#
# Run:  marv run campaigns/actuator_sizing.yaml && marv report results/actuator_sizing
name: actuator_sizing
description: "TLC failure probability over the drive's rate limit x force limit x servo bandwidth, realistic dispersions"
seed: 20240601
samples: 1024
sampler: grid
chunk_size: 512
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
  # the sizing axes (docs/model.md §6b): 4 × 4 × 2 = 32 cells
  - {path: actuator.rate_max_mps, dist: grid, values: [0.5, 1.0, 2.0, 4.0]}
  # 1e9 N is "no force limit": a grid value must be finite, and the servo's demand is at most
  # 2ζ_aω_a(ṙ_max + |ṙ|)·m ≈ 420 /s · 8 m/s · 100 kg ≈ 0.34 MN (ω_a = 300, ṙ_max = 4 m/s)
  - {path: actuator.force_max_n, dist: grid, values: [2000.0, 5000.0, 20000.0, 1.0e9]}
  - {path: actuator.omega_a, dist: grid, values: [150.0, 300.0]}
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
  - {path: initial.wy_dps, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
  - {path: initial.wz_dps, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
outputs:
  histories: {first: 2, worst: 4, metric: overshoot_pct, save_every: 10}
