# The example plug-in's envelope gate (marv check), on campaigns/lqr_quickstart.yaml's 64 runs.
# Measured on 2026-12-24: 0 of 64 failed, the largest overshoot 0.098 %, the largest mass offset
# 0.104 m, settling 1.80 s at the latest. With 64 runs a one-sided 95 % Clopper–Pearson bound
# on 0/64 is 4.6 %: one run past a threshold (7.2 %) still passes a 10 % limit, three (11.8 %)
# fail it. The thresholds are the project's own CI gate's (marv_jax campaigns/bounds/ci.yaml);
# the quantile bound is the paper's 2.25 % overshoot limit at 90/90 (with 64 runs, the 3rd
# largest overshoot, 0.059 % when measured: achieved confidence 0.96).
bounds:
  - {name: failed runs, metric: status, statistic: failure_probability, confidence: 0.95,
     limit: 0.10}
  - {name: overshoot above 0.5 %, metric: overshoot_pct, statistic: failure_probability,
     threshold: 0.5, confidence: 0.95, limit: 0.10}
  - {name: settling later than 2.5 s, metric: settling_time_s, statistic: failure_probability,
     threshold: 2.5, confidence: 0.95, limit: 0.10}
  - {name: mass past 0.3 m, metric: peak_mass_offset_m, statistic: failure_probability,
     threshold: 0.3, confidence: 0.95, limit: 0.10}
  - {name: p90/90 overshoot below the paper's 2.25 %, metric: overshoot_pct, statistic: quantile,
     q: 0.90, confidence: 0.90, limit: 2.25}
