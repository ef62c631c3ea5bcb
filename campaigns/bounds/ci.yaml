# The project's own envelope gate (.ci/run): bounds that the current code meets with margin on
# `marv run campaigns/quickstart.yaml` (64 samples). A change that degrades the controller or
# the model past them fails CI.
bounds:
  - {name: no failed run (P ≤ 10 % at 95 %), metric: status, statistic: failure_probability,
     confidence: 0.95, limit: 0.10}
  - {name: overshoot max, metric: overshoot_pct, statistic: max, limit: 0.5}
  - {name: 95/95 overshoot, metric: overshoot_pct, statistic: quantile, q: 0.95,
     confidence: 0.95, limit: 0.25}
  - {name: settling within 2.5 s, metric: settling_time_s, statistic: max, limit: 2.5}
  - {name: mass within 0.3 m, metric: peak_mass_offset_m, statistic: max, limit: 0.3}
