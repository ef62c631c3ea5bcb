# The main job (since 2026-12-24, docs/findings.md §1): the paper's robustness study in the most
# realistic world the evidence supports. The paper's initial condition and gains (V0 = 7000 m/s,
# h0 = 50 km, flight path −10°, ζ = 0.8, ω_n = 50 rad/s, ω_diff = 10 rad/s, |r| ≤ 0.5 m, a 40°
# roll command); our command (a 40°/s ramp through a critically damped 5 rad/s prefilter,
# triggered at q = 200 kPa: the paper's raw step at 50 km cannot be flown, docs/findings.md §2);
# the default vehicle (docs/model.md §9), trimmed to the air at t = 0 (§3a). Dispersed: every
# non-zero aerodynamic coefficient ±30 % and the density ±10 % (the paper's), a layered wind
# profile under the Table 1 envelope, a layered density, a 1 − cosine gust, severe Dryden
# turbulence, the entry state — and flown as flight software flies it: the loop closed bumpless
# on the first reading with the capture phase (docs/model.md §7c), the hand-over state a
# consistent coning state on every axis (§3e), a strapdown INS of navigation grade (§7d) read
# by a 500 Hz flight computer with one frame (2 ms) of transport delay (§7a). Its continuous
# twin (the true state, no computer: the gradient studies' campaign) is
# campaigns/paper_continuous.yaml.
#
# The hand-over state (ours, stated): the residual motion of the exo-atmospheric attitude
# control, at q ≈ 25 kPa (50 km, 7 km/s; the rows' handover_q_pa). The pitch/yaw mode's own
# frequency there is ω_p = √(−C_m^α q S L / J_y) ≈ 3.5 rad/s, so a random point of its free
# oscillation with an angle of 1σ 0.15° has rates of 1σ ω_p · 0.15° ≈ 0.5 °/s: α, β offsets
# 1σ 0.15° about the trim, α̇, β̇ 1σ 0.5 °/s, and a roll rate 1σ 0.5 °/s (the residual of the
# despin; no held roll rate), each truncated at 3σ.
#
# The INS (ours, stated; docs/model.md §7d): navigation grade (ARW 0.003 °/√h, bias
# instability 0.005 °/h, τ 3600 s), turn-on bias 1σ 0.01 °/h and scale factor 1σ 10 ppm per
# axis, an alignment error of 1σ 0.05° per axis at the hand-over; its driving noise held over
# one frame (tick_s = T_c). Velocity (bias 1σ 0.3 m/s along track, 0.05 m/s per axis) and
# altitude (bias 1σ 30 m, 3 m) as in campaigns/paper_flight_software.yaml. A tactical-grade
# INS (0.15 °/√h, 3 °/h): --set sensors.ins.grade=tactical.
name: paper_dispersion
description: "the main job as flight software flies it: bumpless closure and capture, coning hand-over state, navigation-grade INS, 500 Hz, 2 ms"
seed: 20240601
samples: 10000
sampler: mc
chunk_size: 1024
precision: float64
initial: {trim: true, trim_to: air, handover: coning, alt_m: 50000.0, speed_mps: 7000.0, flight_path_deg: -10.0}
controller: {kind: tlc, rate_hz: 500.0, delay_s: 0.002, zeta: 0.8, omega_n: 50.0, omega_diff: 10.0, feedforward: true,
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
sensors:
  tick_s: 0.002
  model: ins
  ins: {grade: navigation}
  velocity: {noise_mps: 0.05}
  altitude: {noise_m: 3.0}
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
  # body rates 1σ 0.5 °/s after the despin), all truncated at 3σ
  - {path: initial.alt_m, dist: normal, mean: 50000.0, std: 300.0, truncate: 3}
  - {path: initial.speed_mps, dist: normal, mean: 7000.0, std: 20.0, truncate: 3}
  - {path: initial.flight_path_deg, dist: normal, mean: -10.0, std: 0.1, truncate: 3}
  - {path: initial.heading_deg, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
  # the entry state (ours, stated: a navigated entry, 1σ 300 m, 20 m/s, 0.1°, 0.5°) is above;
  # the hand-over state, a consistent coning state (see the head of the file)
  - {path: initial.alpha_offset_deg, dist: normal, mean: 0.0, std: 0.15, truncate: 3}
  - {path: initial.beta_offset_deg, dist: normal, mean: 0.0, std: 0.15, truncate: 3}
  - {path: initial.alpha_rate_dps, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
  - {path: initial.beta_rate_dps, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
  - {path: initial.wx_dps, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
  # the INS's per-run errors, 1σ as above, truncated at 3σ
  - {path: sensors.ins.turn_on_bias_x_dph, dist: normal, mean: 0.0, std: 0.01, truncate: 3}
  - {path: sensors.ins.turn_on_bias_y_dph, dist: normal, mean: 0.0, std: 0.01, truncate: 3}
  - {path: sensors.ins.turn_on_bias_z_dph, dist: normal, mean: 0.0, std: 0.01, truncate: 3}
  - {path: sensors.ins.scale_factor_x_ppm, dist: normal, mean: 0.0, std: 10.0, truncate: 3}
  - {path: sensors.ins.scale_factor_y_ppm, dist: normal, mean: 0.0, std: 10.0, truncate: 3}
  - {path: sensors.ins.scale_factor_z_ppm, dist: normal, mean: 0.0, std: 10.0, truncate: 3}
  - {path: sensors.ins.alignment_x_deg, dist: normal, mean: 0.0, std: 0.05, truncate: 3}
  - {path: sensors.ins.alignment_y_deg, dist: normal, mean: 0.0, std: 0.05, truncate: 3}
  - {path: sensors.ins.alignment_z_deg, dist: normal, mean: 0.0, std: 0.05, truncate: 3}
  - {path: sensors.velocity.bias_mps, dist: normal, mean: 0.0, std: 0.3, truncate: 3}
  - {path: sensors.altitude.bias_m, dist: normal, mean: 0.0, std: 30.0, truncate: 3}
outputs:
  histories: {first: 4, worst: 4, metric: overshoot_pct, save_every: 10}
