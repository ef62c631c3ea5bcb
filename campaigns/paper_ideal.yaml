# What the paper's controller does when authority is unlimited: the raw 40° step of the paper at
# 50 km with the ideal actuator (r ≡ r_c: no servo, no position or rate limit, no mass-motion
# reaction terms), with and without the feed-forward r̄ of eq. (20), and with the consistent
# reference (prefilter states) instead of the pseudo-differentiators.
name: paper_ideal
initial: {trim: true, alt_m: 50000.0, speed_mps: 7000.0, flight_path_deg: -10.0}
controller: {kind: tlc, zeta: 0.8, omega_n: 50.0, omega_diff: 10.0, feedforward: true,
             reference: differentiator}
command: {profile: step, final_deg: 40.0, shaped: false, trigger: time, time_s: 0.0}
actuator: {ideal: true}
sim: {duration_s: 3.0, dt_s: 0.001, save_every: 5}
cases:
  - {name: ideal_ff, description: "raw step, feed-forward on"}
  - {name: ideal_no_ff, description: "raw step, feed-forward off", set: {controller.feedforward: false}}
  - {name: ideal_consistent, description: "step through a 50 rad/s prefilter, reference from its states",
     set: {command.shaped: true, command.shaping_omega: 50.0, command.shaping_zeta: 1.0,
           controller.reference: prefilter}}
  - {name: ideal_pd, description: "raw step, fixed-gain PD designed at 25 kPa",
     set: {controller.kind: pd, controller.pd_design_q_pa: 25000.0}}
