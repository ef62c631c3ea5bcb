# The project's own envelope gate (.ci/run) on `marv run campaigns/quickstart.yaml` (64 samples
# of the main job's physics, campaigns/paper_continuous.yaml: the paper's dispersions in the
# realistic world, the hand-over state on every axis, the continuous law; docs/findings.md §1).
# The limits are unchanged since 2026-12-14. With the bumpless loop closure (2026-12-24) none of
# the 64 runs fails; until then 2 of 64 diverged at the zero-rate start. A
# one-sided 95 % Clopper–Pearson bound on 0/64 is 4.6 %, on 2/64 9.5 %, under the 10 % limit; a
# third failure (11.8 %) fails the gate, as does any degradation that pushes runs past these
# thresholds.
bounds:
  - {name: failed runs, metric: status, statistic: failure_probability, confidence: 0.95,
     limit: 0.10}
  - {name: overshoot above 0.5 %, metric: overshoot_pct, statistic: failure_probability,
     threshold: 0.5, confidence: 0.95, limit: 0.10}
  - {name: settling later than 2.5 s, metric: settling_time_s, statistic: failure_probability,
     threshold: 2.5, confidence: 0.95, limit: 0.10}
  - {name: mass past 0.3 m, metric: peak_mass_offset_m, statistic: failure_probability,
     threshold: 0.3, confidence: 0.95, limit: 0.10}
