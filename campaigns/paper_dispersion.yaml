# The main job: the paper's robustness study (paper §5, Figs. 7–8) in the most realistic world
# the evidence supports (docs/findings.md §1: world iv-c).
#
# The paper's initial condition and gains (V0 = 7000 m/s, h0 = 50 km, flight path −10°,
# ζ = 0.8, ω_n = 50 rad/s, ω_diff = 10 rad/s, |r| ≤ 0.5 m, a 40° roll command); our command
# (a 40°/s ramp through a critically damped 5 rad/s prefilter, triggered at q = 200 kPa: the
# paper's raw step at 50 km cannot be flown, docs/findings.md §2); the default vehicle
# (docs/model.md §9); the vehicle trimmed to the air at t = 0 (docs/model.md §3a).
#
# Dispersions (the plant only — the controller keeps its nominal model):
#  * the paper's: each non-zero aerodynamic coefficient independently ±30 % (uniform; m_z0 and
#    m_z^α independently, which moves the trim), the density factor ±10 %;
#  * the air: a layered wind profile under the Table 1 envelope (per-km speed factor U(0, 1)
#    correlated over ℓ ~ U(2, 10) km, mean direction U(0°, 360°) wandering σ 30° with altitude),
#    a layered density perturbation (σ 2 %, ℓ 5 km), a 1 − cosine gust of 0–30 m/s met between
#    30 and 48 km, Dryden turbulence at MIL-HDBK-1797's severe level (1.55 m/s above 24 km);
#  * the entry state: altitude, speed, flight-path angle, heading, pitch and yaw rates.
#    The entry *roll* rate is 0: the paper's gains cannot capture a residual roll rate at
#    50 km (campaigns/entry_roll_rate.yaml, docs/findings.md), so this campaign asks the paper's
#    question with the roll held when the loop closes.
#
# Run:  marv run campaigns/paper_dispersion.yaml      (→ results/paper_dispersion/)
name: paper_dispersion
description: "paper dispersions in the realistic world (layered air, gust, severe turbulence, entry state; roll captured)"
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
  # the entry state (ours, stated: a navigated entry, 1σ 300 m, 20 m/s, 0.1°, 0.5°; residual
  # body rates 1σ 0.5 °/s after the despin), all truncated at 3σ
  - {path: initial.alt_m, dist: normal, mean: 50000.0, std: 300.0, truncate: 3}
  - {path: initial.speed_mps, dist: normal, mean: 7000.0, std: 20.0, truncate: 3}
  - {path: initial.flight_path_deg, dist: normal, mean: -10.0, std: 0.1, truncate: 3}
  - {path: initial.heading_deg, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
  - {path: initial.wy_dps, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
  - {path: initial.wz_dps, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
outputs:
  histories: {first: 4, worst: 4, metric: overshoot_pct, save_every: 10}
