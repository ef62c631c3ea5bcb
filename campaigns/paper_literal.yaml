# The paper's parameters exactly as printed (paper §5): a raw 40° step at t = 0 from the paper's
# initial condition (V0 = 7000 m/s, h0 = 50 km, −10°), ζ = 0.8, ω_n = 50, ω_diff = 10, |r| ≤ 0.5 m,
# with our servo (docs/model.md §6: ω_a = 300 rad/s, ṙ ≤ 2 m/s). At 50 km the mass can give at most
# ≈ 1.45 rad/s² of roll acceleration against the ≈ 1.7·10³ rad/s² the error loop asks for
# (docs/model.md §8): the actuator saturates at once and stays saturated. Cases: the same with the
# actuator's rate limit lifted, and the same with a 40° step at the paper's bandwidth through
# the prefilter the paper does not mention.
name: paper_literal
initial: {trim: true, alt_m: 50000.0, speed_mps: 7000.0, flight_path_deg: -10.0}
controller: {kind: tlc, zeta: 0.8, omega_n: 50.0, omega_diff: 10.0, feedforward: true,
             reference: differentiator}
command: {profile: step, final_deg: 40.0, shaped: false, trigger: time, time_s: 0.0}
actuator: {omega_a: 300.0, zeta_a: 0.7, rate_max_mps: 2.0, r_max_m: 0.5, r_stop_m: 0.55}
sim: {duration_s: 10.0, dt_s: 0.001, save_every: 10}
cases:
  - {name: literal, description: "raw 40 deg step at 50 km, t = 0"}
  - {name: literal_no_rate_limit, description: "the same, rate limit 1000 m/s",
     set: {actuator.rate_max_mps: 1000.0}}
  - {name: literal_pd, description: "the same with the fixed-gain PD baseline",
     set: {controller.kind: pd, controller.pd_design_q_pa: 25000.0}}
