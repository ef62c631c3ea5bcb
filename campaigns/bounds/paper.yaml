# The paper's claim as an envelope (paper §5): the roll overshoot stays below the 2.25 % the
# paper reports for ±30 % aerodynamic and ±10 % density variations, at the 99th percentile
# with 90 % confidence (Wilks, needs ≥ 230 runs), and runs rarely fail.
bounds:
  - {name: p99/90 overshoot below the paper's 2.25 %, metric: overshoot_pct, statistic: quantile,
     q: 0.99, confidence: 0.90, limit: 2.25}
  - {name: P(overshoot > 2.25 % or failure) ≤ 1 % at 95 %, metric: overshoot_pct,
     statistic: failure_probability, threshold: 2.25, confidence: 0.95, limit: 0.01}
  - {name: P(failed run) ≤ 1 % at 95 %, metric: status, statistic: failure_probability,
     confidence: 0.95, limit: 0.01}
  - {name: P(mass past 0.3 m or failure) ≤ 1 % at 95 %, metric: peak_mass_offset_m,
     statistic: failure_probability, threshold: 0.3, confidence: 0.95, limit: 0.01}
# On 2026-12-24 the main job became the flight-software world (docs/findings.md §1): 0 of its
# 10 000 runs fail, so every bound above holds with P(failure) ≤ 0.03 % at 95 %; the limits are
# unchanged (the paper's). A strict bound — {metric: peak_mass_offset_m, statistic: max, limit:
# 0.5} — would hold on this sample, but marv rare puts P(failure) at ≈ 9·10⁻⁵: one failed run
# in 10 000 (counted as +∞) is then an even bet, so it is not a gate.
