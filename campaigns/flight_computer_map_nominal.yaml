# The paper's nominal case (campaigns/paper_nominal.yaml: no dispersion, no wind) on a flight
# computer: one run per (rate, delay) cell of the grid of campaigns/flight_computer_map.yaml.
#
# Run:  marv run campaigns/flight_computer_map_nominal.yaml
name: flight_computer_map_nominal
description: "nominal TLC over flight-computer rate x delay"
seed: 1
samples: 20
sampler: grid
chunk_size: 24
precision: float64
initial: {trim: true, alt_m: 50000.0, speed_mps: 7000.0, flight_path_deg: -10.0}
controller: {kind: tlc, rate_hz: 500.0, zeta: 0.8, omega_n: 50.0, omega_diff: 10.0, feedforward: true,
             reference: differentiator,
             pd_design_q_pa: 200000.0}  # the PD baseline is designed at the command's q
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
  - {path: controller.rate_hz, dist: grid, values: [500.0, 250.0, 100.0, 50.0]}
  - {path: controller.delay_s, dist: grid, values: [0.0, 0.002, 0.004, 0.01, 0.02]}
outputs:
  histories: {first: 0, worst: 4, metric: overshoot_pct, save_every: 10}
