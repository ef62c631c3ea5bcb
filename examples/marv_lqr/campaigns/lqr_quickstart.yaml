# The example plug-in's campaign: the quickstart's world (campaigns/quickstart.yaml in marv_jax:
# the paper's ±30 % aerodynamics and ±10 % density, layered wind and density, a gust, severe
# Dryden turbulence, the coning hand-over, the loop closed bumpless) flown by marv_lqr's
# ScheduledLQR instead of the built-in TLC, 64 samples:
#
#   pip install -e examples/marv_lqr            # once: the plug-in and its entry point
#   marv run examples/marv_lqr/campaigns/lqr_quickstart.yaml --out results/lqr_quickstart
#   marv check results/lqr_quickstart --bounds examples/marv_lqr/campaigns/bounds.yaml
#
# `entry: lqr_roll` (the entry point the package declares) names the same law.
name: lqr_quickstart
description: "the quickstart's world flown by the scheduled LQR plug-in (marv_lqr)"
seed: 20240601
samples: 64
sampler: mc
chunk_size: 32
precision: float64
initial: {trim: true, trim_to: air, handover: coning, alt_m: 50000.0, speed_mps: 7000.0, flight_path_deg: -10.0}
controller:
  kind: plugin
  entry: "marv_lqr.lqr:ScheduledLQR"
  # the cost's weights: ω = 50 rad/s at the command's 200 kPa, ≈ 12 rad/s at the 50 km hand-over
  gains: {w_error: 2225.0, w_rate: 0.5, w_mass: 1.0}
  omega_diff: 10.0          # the reference's pseudo-differentiators (as the TLC's)
  reference: differentiator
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
  # the entry state (ours, stated: a navigated entry, 1σ 300 m, 20 m/s, 0.1°, 0.5°), all
  # truncated at 3σ
  - {path: initial.alt_m, dist: normal, mean: 50000.0, std: 300.0, truncate: 3}
  - {path: initial.speed_mps, dist: normal, mean: 7000.0, std: 20.0, truncate: 3}
  - {path: initial.flight_path_deg, dist: normal, mean: -10.0, std: 0.1, truncate: 3}
  - {path: initial.heading_deg, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
  # the hand-over state, a consistent coning state (see the head of the file)
  - {path: initial.alpha_offset_deg, dist: normal, mean: 0.0, std: 0.15, truncate: 3}
  - {path: initial.beta_offset_deg, dist: normal, mean: 0.0, std: 0.15, truncate: 3}
  - {path: initial.alpha_rate_dps, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
  - {path: initial.beta_rate_dps, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
  - {path: initial.wx_dps, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
outputs:
  histories: {first: 4, worst: 4, metric: overshoot_pct, save_every: 10}
