# The default vehicle (docs/model.md §9) at the paper's initial condition (V0 = 7000 m/s, h0 = 50 km,
# flight path −10°: descending), trimmed at α = 5°, mass centred, no roll command.
name: trim_50km
initial: {trim: true, alt_m: 50000.0, speed_mps: 7000.0, flight_path_deg: -10.0}
controller: {kind: open_loop}
sim: {duration_s: 10.0, dt_s: 0.001, save_every: 10}
