# A small grid campaign (sampler: grid, docs in marv_jax/engine/sampling.py): the paper's TLC autopilot
# over its bandwidth controller.omega_n × the moving mass's rate limit actuator.rate_max_mps,
# 3 × 3 cells with 4 Monte-Carlo repeats each of the paper's aerodynamic (±30 %) and density
# (±10 %) dispersions = 36 runs. The vehicle starts trimmed at 36 km (q ≈ 180 kPa), the paper's
# 40° shaped ramp is commanded at t = 0.5 s, 4 s are flown; the lowest rate limit (0.4 m/s)
# fails in most runs. About 25 s on 2 CPU cores:
#
#   marv run campaigns/checks/grid_example.yaml        # → results/grid_example/
#   marv report results/grid_example --map-metric overshoot_pct --map-stat max
#
# The report's "Map" section draws P(failure) per cell (failures/runs and the one-sided 95 %
# Clopper–Pearson upper bound) and map.csv; growing `samples` by 9 adds one repeat in place.
name: grid_example
description: "TLC omega_n x mass rate limit, 3 x 3 cells x 4 repeats"
seed: 20240607
samples: 36
sampler: grid
chunk_size: 36
initial: {trim: true, alt_m: 36000.0, speed_mps: 7000.0, flight_path_deg: -10.0}
controller: {kind: tlc, zeta: 0.8, omega_n: 50.0, omega_diff: 10.0, feedforward: true,
             reference: differentiator}
command: {profile: ramp, final_deg: 40.0, rate_dps: 40.0, shaped: true, shaping_omega: 5.0,
          shaping_zeta: 1.0, trigger: time, time_s: 0.5}
actuator: {omega_a: 300.0, zeta_a: 0.7, rate_max_mps: 2.0, r_max_m: 0.5, r_stop_m: 0.55}
sim: {duration_s: 4.0, dt_s: 0.001, save_every: 10}
dispersions:
  - {path: controller.omega_n, dist: grid, values: [40.0, 60.0, 80.0]}
  - {path: actuator.rate_max_mps, dist: grid, values: [0.4, 0.7, 1.0]}
  - {group: aero, paths: [aero.cy_alpha, aero.mz0, aero.mz_alpha], dist: relative, pct: 30}
  - {path: atmosphere.density_factor, dist: relative, pct: 10}
outputs:
  histories: {first: 0, worst: 0}  # no re-runs with history: one compile only
