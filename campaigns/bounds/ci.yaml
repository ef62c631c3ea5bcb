# The project's own envelope gate (.ci/run) on `marv run campaigns/quickstart.yaml` (64 samples
# of the paper's dispersion physics). The current code meets these with margin: 1 of the 64 runs
# fails (sample 27: a rate-limit divergence, status not_settled — a real finding, see README),
# and a one-sided 95 % Clopper–Pearson bound on 1/64 is 7.2 %. Three failures (11.8 %) fail the
# gate, as does any degradation that pushes runs past these thresholds.
bounds:
  - {name: failed runs, metric: status, statistic: failure_probability, confidence: 0.95,
     limit: 0.10}
  - {name: overshoot above 0.5 %, metric: overshoot_pct, statistic: failure_probability,
     threshold: 0.5, confidence: 0.95, limit: 0.10}
  - {name: settling later than 2.5 s, metric: settling_time_s, statistic: failure_probability,
     threshold: 2.5, confidence: 0.95, limit: 0.10}
  - {name: mass past 0.3 m, metric: peak_mass_offset_m, statistic: failure_probability,
     threshold: 0.3, confidence: 0.95, limit: 0.10}
