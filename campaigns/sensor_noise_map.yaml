# Which sensor error breaks the paper's TLC? campaigns/paper_flight_software.yaml (the main
# job's dispersions, a 500 Hz flight computer with one frame of delay, biased sensors) over a
# grid of the gyros' noise per reading × the attitude's noise per reading, 50 repeats a cell.
# A tactical-grade gyro (0.15 °/√h) reads 0.056 °/s per sample at 500 Hz; 0.002 °/s is a
# navigation-grade one (0.005 °/√h).
#
# Run:  marv run campaigns/sensor_noise_map.yaml && marv report results/sensor_noise_map
name: sensor_noise_map
description: "TLC failure probability over gyro noise x attitude noise, 500 Hz, 1 frame"
seed: 20240601
samples: 900
sampler: grid
chunk_size: 450
precision: float64
initial: {trim: true, trim_to: air, alt_m: 50000.0, speed_mps: 7000.0, flight_path_deg: -10.0}
controller: {kind: tlc, rate_hz: 500.0, delay_s: 0.002, zeta: 0.8, omega_n: 50.0, omega_diff: 10.0, feedforward: true,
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
sim: {duration_s: 18.0, dt_s: 0.0005, save_every: 10}
wind: {model: layered, scale: 1.0, correlation_length_m: 5000.0, direction_std_deg: 30.0,
       knot_spacing_m: 1000.0}
atmosphere: {model: layered, layered_std: 0.02, correlation_length_m: 5000.0}
gust: {shape: pulse, amplitude_mps: 15.0, length_m: 500.0, onset: altitude,
       onset_alt_m: 40000.0, azimuth_deg: 90.0, elevation_deg: 0.0}
turbulence: {intensity: severe, scale: 1.0, length_m: 533.4, tick_s: 0.004}
# The sensors (ours, stated; docs/findings.md): a tactical-grade IMU (angle random walk
# 0.15 °/√h, i.e. σ = 0.0025 °/√s × √f_c per reading: 0.056 °/s at 500 Hz, 0.040 °/s at
# 250 Hz; turn-on bias 1σ 10 °/h), the navigation solution's attitude (alignment bias 1σ 0.05°,
# 0.001° per reading), velocity (bias 1σ 0.3 m/s along track, 0.05 m/s per axis) and altitude
# (bias 1σ 30 m, 3 m). No lags: a 200 Hz gyro's ≈ 0.8 ms is under 2 steps (docs/model.md §7a).
sensors:
  roll: {noise_deg: 0.001}
  pitch: {noise_deg: 0.001}
  yaw: {noise_deg: 0.001}
  rate_x: {noise_dps: 0.056}
  rate_y: {noise_dps: 0.056}
  rate_z: {noise_dps: 0.056}
  velocity: {noise_mps: 0.05}
  altitude: {noise_m: 3.0}
dispersions:
  - {path: aero.cx0, dist: relative, pct: 30}
  - {path: aero.cx_alpha2, dist: relative, pct: 30}
  - {path: aero.cx_beta2, dist: relative, pct: 30}
  - {path: aero.cy_alpha, dist: relative, pct: 30}
  - {path: aero.cz_beta, dist: relative, pct: 30}
  - {path: aero.mx_beta, dist: relative, pct: 30}
  - {path: aero.mx_wx, dist: relative, pct: 30}
  - {path: aero.my_beta, dist: relative, pct: 30}
  - {path: aero.my_wy, dist: relative, pct: 30}
  - {path: aero.mz0, dist: relative, pct: 30}
  - {path: aero.mz_alpha, dist: relative, pct: 30}
  - {path: aero.mz_wz, dist: relative, pct: 30}
  - {path: atmosphere.density_factor, dist: relative, pct: 10}
  - {path: wind.azimuth_deg, dist: uniform, low: 0.0, high: 360.0}
  # the drawn air: the layered profile's vertical correlation length (its knots come from the
  # sample's key), a discrete 1 − cosine gust met somewhere between 30 and 48 km
  - {path: wind.correlation_length_m, dist: uniform, low: 2000.0, high: 10000.0}
  - {path: gust.amplitude_mps, dist: uniform, low: 0.0, high: 30.0}
  - {path: gust.length_m, dist: uniform, low: 150.0, high: 1500.0}
  - {path: gust.onset_alt_m, dist: uniform, low: 30000.0, high: 48000.0}
  - {path: gust.azimuth_deg, dist: uniform, low: 0.0, high: 360.0}
  - {path: gust.elevation_deg, dist: uniform, low: -30.0, high: 30.0}
  # the entry state (ours, stated: a navigated entry, 1σ 300 m, 20 m/s, 0.1°, 0.5°; residual
  # body rates 1σ 0.5 °/s after the despin), all truncated at 3σ
  - {path: initial.alt_m, dist: normal, mean: 50000.0, std: 300.0, truncate: 3}
  - {path: initial.speed_mps, dist: normal, mean: 7000.0, std: 20.0, truncate: 3}
  - {path: initial.flight_path_deg, dist: normal, mean: -10.0, std: 0.1, truncate: 3}
  - {path: initial.heading_deg, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
  - {path: initial.wy_dps, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
  - {path: initial.wz_dps, dist: normal, mean: 0.0, std: 0.5, truncate: 3}
  # the sensors' biases, 1σ as above, truncated at 3σ
  - {path: sensors.roll.bias_deg, dist: normal, mean: 0.0, std: 0.05, truncate: 3}
  - {path: sensors.pitch.bias_deg, dist: normal, mean: 0.0, std: 0.05, truncate: 3}
  - {path: sensors.yaw.bias_deg, dist: normal, mean: 0.0, std: 0.05, truncate: 3}
  - {path: sensors.rate_x.bias_dps, dist: normal, mean: 0.0, std: 0.0028, truncate: 3}
  - {path: sensors.rate_y.bias_dps, dist: normal, mean: 0.0, std: 0.0028, truncate: 3}
  - {path: sensors.rate_z.bias_dps, dist: normal, mean: 0.0, std: 0.0028, truncate: 3}
  - {path: sensors.velocity.bias_mps, dist: normal, mean: 0.0, std: 0.3, truncate: 3}
  - {path: sensors.altitude.bias_m, dist: normal, mean: 0.0, std: 30.0, truncate: 3}
  # the grid axes, last (every other draw is then paper_flight_software's): the gyros' noise
  # per reading (one draw for the three), the attitude's
  - {group: gyro_noise, paths: [sensors.rate_x.noise_dps, sensors.rate_y.noise_dps,
                                sensors.rate_z.noise_dps],
     dist: grid, values: [0.0, 0.002, 0.005, 0.01, 0.02, 0.056]}
  - {group: attitude_noise, paths: [sensors.roll.noise_deg, sensors.pitch.noise_deg,
                                    sensors.yaw.noise_deg],
     dist: grid, values: [0.0, 0.001, 0.01]}
outputs:
  histories: {first: 2, worst: 2, metric: overshoot_pct, save_every: 10}
