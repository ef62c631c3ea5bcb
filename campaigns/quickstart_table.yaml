# The quickstart (campaigns/quickstart.yaml: the main job's physics, continuous law, 64 samples)
# flown on a tabulated aerodynamic model instead of the analytic one: how to bring your own
# aerodynamic data (docs/model.md §4a). tables/default_aero.csv is the default vehicle's
# analytic model sampled on Mach {1, 40} × α ±20° by 2° × β ±10° by 2°
# (`python tools/aero_table.py campaigns/tables/default_aero.csv --alpha 20 2 --beta 10 2`;
# replace it with your own file of the same columns). The ±30 % aerodynamic dispersions become
# one factor per tabulated coefficient (a factor on m_z scales m_z0 and m_z^α together, so it
# keeps the trim; an offset on m_z moves it).
#
#   marv run campaigns/quickstart_table.yaml        # → results/quickstart_table/
name: quickstart_table
description: "the quickstart flown on a tabulated aerodynamic model (aero.model: table)"
seed: 20240601
samples: 64
sampler: mc
chunk_size: 32
precision: float64
initial: {trim: true, trim_to: air, handover: coning, alt_m: 50000.0, speed_mps: 7000.0, flight_path_deg: -10.0}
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
aero: {model: table, table: tables/default_aero.csv}
actuator: {omega_a: 300.0, zeta_a: 0.7, rate_max_mps: 2.0, r_max_m: 0.5, r_stop_m: 0.55}
sim: {duration_s: 18.0, dt_s: 0.002, save_every: 10}
wind: {model: layered, scale: 1.0, correlation_length_m: 5000.0, direction_std_deg: 30.0,
       knot_spacing_m: 1000.0}
atmosphere: {model: layered, layered_std: 0.02, correlation_length_m: 5000.0}
gust: {shape: pulse, amplitude_mps: 15.0, length_m: 500.0, onset: altitude,
       onset_alt_m: 40000.0, azimuth_deg: 90.0, elevation_deg: 0.0}
turbulence: {intensity: severe, scale: 1.0, length_m: 533.4, tick_s: 0.004}
dispersions:
  - {path: aero.table_factors.cx, dist: relative, pct: 30}
  - {path: aero.table_factors.cy, dist: relative, pct: 30}
  - {path: aero.table_factors.cz, dist: relative, pct: 30}
  - {path: aero.table_factors.mx, dist: relative, pct: 30}
  - {path: aero.table_factors.mx_wx, dist: relative, pct: 30}
  - {path: aero.table_factors.my, dist: relative, pct: 30}
  - {path: aero.table_factors.my_wy, dist: relative, pct: 30}
  - {path: aero.table_factors.mz, dist: relative, pct: 30}
  - {path: aero.table_factors.mz_wz, dist: relative, pct: 30}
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
