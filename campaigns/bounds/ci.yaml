# The project's own envelope gate (.ci/run) on `marv run campaigns/quickstart.yaml` (64 samples
# of the main campaign's physics: the paper's dispersions in the realistic world, roll captured
# at entry; docs/findings.md). The limits are unchanged since the ground-trimmed start of
# 2026-12-14, which lost sample 27 before the command. In the realistic world 2 of the 64 runs
# diverge before the command (entry pitch/yaw rates at 50 km: P(failure) ≈ 0.8 % on 10 000
# samples of the same physics, so 2 of 64 is an unlucky draw, not a different world); a
# one-sided 95 % Clopper–Pearson bound on 2/64 is 9.5 %, under the 10 % limit. A third failure
# (11.8 %) fails the gate, as does any degradation that pushes runs past these thresholds.
bounds:
  - {name: failed runs, metric: status, statistic: failure_probability, confidence: 0.95,
     limit: 0.10}
  - {name: overshoot above 0.5 %, metric: overshoot_pct, statistic: failure_probability,
     threshold: 0.5, confidence: 0.95, limit: 0.10}
  - {name: settling later than 2.5 s, metric: settling_time_s, statistic: failure_probability,
     threshold: 2.5, confidence: 0.95, limit: 0.10}
  - {name: mass past 0.3 m, metric: peak_mass_offset_m, statistic: failure_probability,
     threshold: 0.3, confidence: 0.95, limit: 0.10}
