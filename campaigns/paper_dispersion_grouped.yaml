# Monte-Carlo version of the paper's robustness study with ONE aerodynamic factor (paper §5).
# The scenario sections below mirror campaigns/paper_nominal.yaml (keep them in sync): the
# paper's initial condition and gains (V0 = 7000 m/s, h0 = 50 km, flight path −10°, ζ = 0.8,
# ω_n = 50 rad/s, ω_diff = 10 rad/s, |r| ≤ 0.5 m, a 40° roll command), our command choice
# (a 40°/s ramp through a critically damped prefilter at 5 rad/s, triggered at q = 200 kPa;
# see paper_nominal.yaml for why), the default vehicle (docs/model.md §9).
#
# Dispersions (the plant only — the controller keeps its nominal model, docs/model.md §7):
#  * every non-zero aerodynamic coefficient scaled by ONE shared factor 1 + u, u uniform on
#    ±30 % (a group: one draw, column group.aero_all), which keeps the trim angle (docs/model.md §4) —
#    the reading of "±30 % aerodynamic coefficients" that paper_aero.yaml's corners use;
#    paper_dispersion.yaml disperses them independently;
#  * density factor ±10 % (uniform);
#  * wind: scale uniform on [0, 1] of the Table 1 envelope, azimuth uniform on [0°, 360°).
#
# Run:  marv run campaigns/paper_dispersion_grouped.yaml
#       (→ results/paper_dispersion_grouped/)
name: paper_dispersion_grouped
description: "all aerodynamic coefficients scaled by one shared ±30 % factor, ±10 % density, random wind"
seed: 20240601
samples: 10000
sampler: mc
chunk_size: 1024
precision: float64
initial: {trim: true, alt_m: 50000.0, speed_mps: 7000.0, flight_path_deg: -10.0}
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
  - group: aero_all
    paths: [aero.cx0, aero.cx_alpha2, aero.cx_beta2, aero.cy_alpha, aero.cz_beta, aero.mx_beta,
            aero.mx_wx, aero.my_beta, aero.my_wy, aero.mz0, aero.mz_alpha, aero.mz_wz]
    dist: relative
    pct: 30
  - {path: atmosphere.density_factor, dist: relative, pct: 10}
  - {path: wind.scale, dist: uniform, low: 0.0, high: 1.0}
  - {path: wind.azimuth_deg, dist: uniform, low: 0.0, high: 360.0}
outputs:
  histories: {first: 4, worst: 4, metric: overshoot_pct, save_every: 10}
