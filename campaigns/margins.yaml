# Linear stability margins of the roll loop (docs/model.md §6, §7a; marv_jax/studies/margins.py): the
# paper's nominal case, the physics of campaigns/paper_nominal.yaml unchanged. A scenario file,
# not a campaign. Run
#
#     marv margins campaigns/margins.yaml --at-q 200000
#     marv margins campaigns/margins.yaml --at-q 200000 --delay 0.006   # a 250 Hz computer, 1 frame
#     marv margins campaigns/margins.yaml --at-time 16 --out margins.json
#     marv margins campaigns/margins.yaml --at-q 200000 --set controller.omega_n=40
#
# It flies this scenario, linearises the whole 6-DOF closed loop (jax.jacfwd, frozen time) about
# the state at that flight condition and prints GM, PM, the gain crossover and the delay margin
# with the loop broken at the mass command r_c and, separately, at the roll measurement γ.
# --delay adds a pure delay to the loop (a flight computer of period T_c: ≈ 1.5 T_c with one
# frame of computation). The command is triggered at q = 200 kPa: --at-q 200000 is the moment the
# manoeuvre starts (mass centred, no roll rate), where the margins agree with the linear loop of
# docs/model.md §6 (GM 13.0 dB, PM 46.5° at 85 rad/s) within the 6-DOF couplings (+0.4 dB, +0.6°).
name: margins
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
