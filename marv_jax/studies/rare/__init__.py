"""Small failure probabilities: subset simulation, FORM + importance sampling, plain Monte Carlo
(``marv rare``).

A campaign of 10 000 samples cannot resolve P ≈ 10⁻⁴. This package estimates
P(F), F = {y(θ) > x}, y a metric of the run with failed runs counted as +∞, with far fewer
model runs, by working in **standard-normal space**: every dispersed input θ_d is a function of
one coordinate u_d ~ N(0, 1) through θ_d = F_d⁻¹(Φ(u_d)) (the campaign's own inverse CDFs, so
a point has exactly the campaign's distribution), and the layered air's standard normals are
coordinates too (:mod:`.campaign`).

The estimators are generic: they see a batched function ``limit_state(u, noise) → y`` with
u (N, d) float64 and noise (N,) int64 (:mod:`.limit_state`) and know nothing of the vehicle.

* :func:`subset_simulation` — Au & Beck (2001), the chains by aCS (Papaioannou et al. 2015,
  the default) or MMA; its CoV and 95 % interval by the jackknife over the levels' genealogy
  (:func:`genealogy_variance`), with Au & Beck's δ and their bound Σ δ_i beside it
  (:mod:`.subset`, where the measured coverage is given).
* :func:`form_search` + :func:`importance_sampling` — the most probable point u* of a smooth
  surrogate's limit state (HL-RF) then n points from N(u*, I), weights φ(u)/φ(u − u*), the
  Kish effective sample size of the weights of the failed points.
* :func:`monte_carlo` — p̂ = k/n with its Clopper–Pearson interval.

Modules, in import order (each imports only modules above it in this list, so there is no
circle; ``tests/test_layout.py`` checks it and that none exceeds 500 lines)::

    limit_state   what an estimator sees: (u, noise) → y [, rows]; failed runs +∞; noise seeds
    statistics    the log-normal interval of an estimate with a CoV; Au & Beck's γ
    levels        one level's samples (Level), its threshold b_i, the order of its seeds
    state         a run's saved levels (resumable), under a fingerprint of its settings
    genealogy     each sample's level-0 root; the jackknife (and sandwich) variance of ln p̂
    proposals     the chains' proposal (aCS, MMA) and one level's Markov chains
    subset        subset simulation, its defaults and settings' checks, its result
    form          FORM's design point (HL-RF)
    montecarlo    importance sampling and plain Monte Carlo
    campaign      the campaign adapter: a campaign as a limit state (CampaignProblem)
    surrogate     FORM's smooth surrogate of a campaign (CampaignSurrogate, jax.grad)
    failures      the most probable failure points as a runnable cases file, and their re-run
    report        rare.md from rare.json's summary
    driver        marv rare: the problem, the estimator, the output folder

The modules above ``campaign`` import neither JAX nor the engine; those from ``campaign`` on
import them inside their functions, so ``marv rare`` checks its arguments before JAX starts.
"""

from marv_jax.scenario.config import ConfigError
from marv_jax.studies.rare.campaign import (
    NOISE_BLOCK_POWER,
    CampaignProblem,
    noise_block_starts,
    noise_keys,
)
from marv_jax.studies.rare.driver import DEFAULT_SURROGATE, run_rare
from marv_jax.studies.rare.failures import cases_file, most_probable, verify_cases
from marv_jax.studies.rare.form import FormResult, form_search
from marv_jax.studies.rare.genealogy import Genealogy, genealogy_variance, level_roots
from marv_jax.studies.rare.levels import Level, level_threshold, seed_order
from marv_jax.studies.rare.limit_state import FAIL_ONLY_THRESHOLD, NOISE_SEEDS, LimitState
from marv_jax.studies.rare.montecarlo import SamplingResult, importance_sampling, monte_carlo
from marv_jax.studies.rare.proposals import PROPOSALS, START_SPREAD, Proposal, markov_level
from marv_jax.studies.rare.report import jsonable, markdown
from marv_jax.studies.rare.statistics import (
    Z95,
    correlation_factor,
    lognormal_interval,
)
from marv_jax.studies.rare.subset import (
    COVERAGE_TEXT,
    DEFAULT_ADAPT_WITHIN,
    DEFAULT_N,
    DEFAULT_NOISE_REFRESH,
    DEFAULT_P0,
    DEFAULT_PROPOSAL,
    DEPTH,
    DEPTH_HELD,
    DEPTH_HELD_NOISE_REFRESH,
    DEPTH_LEVEL_SIZES,
    DEPTH_MAX_RUNS,
    DEPTH_N,
    DEPTH_NOISE_BLOCKS,
    DEPTH_NOISE_REFRESH,
    MAX_NOISE_BLOCKS,
    SubsetResult,
    check_subset_settings,
    subset_simulation,
)
from marv_jax.studies.rare.surrogate import FORM_SURROGATE, CampaignSurrogate

__all__ = [
    # the estimators and their results
    "subset_simulation", "SubsetResult", "importance_sampling", "monte_carlo", "SamplingResult",
    "form_search", "FormResult",
    # subset simulation's settings, defaults and pieces
    "check_subset_settings", "Proposal", "PROPOSALS", "START_SPREAD", "DEFAULT_P0", "DEFAULT_N",
    "DEFAULT_PROPOSAL", "DEFAULT_ADAPT_WITHIN", "DEFAULT_NOISE_REFRESH", "DEPTH_N",
    "DEPTH_MAX_RUNS", "DEPTH", "DEPTH_LEVEL_SIZES", "DEPTH_NOISE_REFRESH", "MAX_NOISE_BLOCKS",
    "DEPTH_HELD", "DEPTH_HELD_NOISE_REFRESH", "DEPTH_NOISE_BLOCKS",
    "COVERAGE_TEXT",
    "Level", "level_threshold", "seed_order", "markov_level",
    "level_roots", "Genealogy", "genealogy_variance",
    # statistics
    "Z95", "lognormal_interval", "correlation_factor",
    # the limit state
    "LimitState", "NOISE_SEEDS", "FAIL_ONLY_THRESHOLD",
    # the campaign
    "CampaignProblem", "noise_keys", "noise_block_starts", "NOISE_BLOCK_POWER",
    "CampaignSurrogate", "FORM_SURROGATE", "DEFAULT_SURROGATE",
    "most_probable", "cases_file", "verify_cases",
    # the command
    "run_rare", "markdown", "jsonable", "ConfigError",
]
