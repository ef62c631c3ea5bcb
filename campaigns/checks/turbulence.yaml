# Dryden turbulence check (docs/model.md §3d): the vehicle flies straight and level through still
# air (no aerodynamics, no gravity, wind profile 0, open loop with the mass centred), so its
# airspeed is exactly V = 7000 m/s at h = 40 km for the whole run and the only air motion is the
# turbulence. σ is a constant 2 m/s (custom) and L = 533.4 m (1750 ft, MIL-F-8785C above
# 2000 ft): τ = L/V = 76.2 ms, against a noise tick of 4 ms (T_n/τ = 0.052). The spectra in time
# are then Φ(ω) = Φ(Ω)/V with ω = ΩV, corner at V/L = 13.1 rad/s. tests/model/test_environment.py
# runs several samples of it (different keys) and checks the variance, the spectra and the
# cross-correlation of u, v, w, and that the realisation does not depend on sim.dt_s.
name: turbulence
seed: 0
environment: {aerodynamics: false, gravity: false}
initial: {alt_m: 40000.0, speed_mps: 7000.0, flight_path_deg: 0.0}
controller: {kind: open_loop}
wind: {scale: 0.0}
turbulence: {intensity: custom, sigma_mps: 2.0, length_m: 533.4, tick_s: 0.004}
sim: {duration_s: 16.0, dt_s: 0.001, save_every: 1}
