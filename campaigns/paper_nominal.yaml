# The paper's nominal case (paper §5, docs/model.md §8) on the default vehicle (docs/model.md §9, ours).
#
# Initial condition and gains are the paper's: V0 = 7000 m/s, h0 = 50 km, flight path −10°
# (descending), ζ = 0.8, ω_n = 50 rad/s, ω_diff = 10 rad/s, |r| ≤ 0.5 m, a 40° roll command.
# The command is ours, chosen so that the default vehicle can fly it without saturating:
#  * When: triggered at q = 200 kPa (t ≈ 12.4 s, h ≈ 35.5 km). At 50 km the mass can give at most
#    ≈ 1.45 rad/s² of roll acceleration (docs/model.md §8); at 200 kPa about 12 rad/s².
#  * Shape: a 40°/s ramp through a critically damped prefilter (ω_c = 5 rad/s). The reference
#    then has a continuous acceleration. A step through the same prefilter has an acceleration
#    jump; the pseudo-differentiators (ω_diff = 10) lag it, the 50 rad/s error loop fights the lag,
#    the mass hits its 2 m/s rate limit and the rate-limited loop diverges (see README: shaped
#    steps with ω_c ≥ 2 rad/s fail at 200 kPa; ω_c = 1.5 just flies).
name: paper_nominal
initial: {trim: true, alt_m: 50000.0, speed_mps: 7000.0, flight_path_deg: -10.0}
controller: {kind: tlc, zeta: 0.8, omega_n: 50.0, omega_diff: 10.0, feedforward: true,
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
sim: {duration_s: 18.0, dt_s: 0.001, save_every: 10}
