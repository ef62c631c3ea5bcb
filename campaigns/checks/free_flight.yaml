# Invariant check (docs/model.md §5): no aerodynamics, no gravity, the mass moving sinusoidally on both
# body axes, non-zero initial body rates on all three axes. The system angular momentum about the
# system centre of mass is constant in ground axes and the system centre of mass moves in a
# straight line. The servo is slowed (ω_a = 60 rad/s) so that RK4 at 1 ms resolves it finely.
name: free_flight
environment: {aerodynamics: false, gravity: false, wind: false}
initial:
  trim: false
  alt_m: 50000.0
  speed_mps: 100.0
  flight_path_deg: 0.0
  pitch_deg: 5.0
  yaw_deg: -3.0
  roll_deg: 10.0
  wx_dps: 60.0
  wy_dps: -8.0
  wz_dps: 12.0
actuator: {omega_a: 60.0, zeta_a: 0.7, rate_max_mps: 5.0}
controller: {kind: open_loop}
mass_command:
  y: {amplitude_m: 0.15, frequency_hz: 0.7}
  z: {amplitude_m: 0.25, frequency_hz: 1.1}
sim: {duration_s: 5.0, dt_s: 0.001, save_every: 1}
