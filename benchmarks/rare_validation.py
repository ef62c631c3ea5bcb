"""The rare-event validation tables at ``rare.subset_simulation``'s current defaults: the seeded
single runs of ``tests/studies/test_rare.py`` (the same problems and seeds), the coverage of the
stated interval over repeated seeds (the genealogy's jackknife CoV, and Au & Beck's for
comparison), the depth rows (266 dimensions, P = 10⁻⁴ in ≤ 5 000 runs and 10⁻⁶ in ≤ 15 000,
with and without the held noise of ``benchmarks/rare_analogue.py``) and, where it is installed
(the ``bench`` extra), OpenTURNS' ``SubsetSampling`` on the same noise-free problems at the same
budget as a reference row.

Usage: python -m benchmarks.rare_validation [--seeds 200] [--ot-seeds 100] [--only single,
    coverage,depth,openturns] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
from scipy import special, stats

from benchmarks.rare_analogue import analogue
from marv_jax.studies import rare
from tests.studies.test_rare import (
    _noise_fast,
    _noise_normal,
    irwin_hall_sf,
    linear,
    series_system,
    series_system_reference,
)

DEPTH_N = {1e-4: (rare.DEFAULT_N, 5000), 1e-6: (rare.DEPTH_N, rare.DEPTH_MAX_RUNS)}  # P → N, cap


def single_runs() -> list[dict]:
    """The tests' seeded single runs, at the defaults: (problem, exact P, result)."""
    rows = []
    for beta in (2.0, 3.0, 4.0, 5.0):
        f, _ = linear(beta, 20)
        rows.append((f"linear, 20 dims, β = {beta:g}", float(stats.norm.sf(beta)),
                     rare.subset_simulation(f, 20, seed=7, threshold=beta, noise=False)))
    rows.append(("four-branch series system, k = 7 (quadrature)", series_system_reference(7.0),
                 rare.subset_simulation(series_system(7.0), 2, seed=3, threshold=0.0,
                                        noise=False)))
    rows.append(("6 uniform inputs, Σx > 5.2 (Irwin–Hall)", irwin_hall_sf(5.2, 6),
                 rare.subset_simulation(lambda u, _n: special.ndtr(u).sum(axis=1), 6, seed=11,
                                        threshold=5.2, noise=False)))
    b = 3.5 * math.sqrt(2)
    rows.append(("u₁ + ω > 3.5√2, ω the per-run noise", float(stats.norm.sf(3.5)),
                 rare.subset_simulation(lambda u, nz: u[:, 0] + _noise_normal(nz), 2, seed=5,
                                        threshold=b, noise=True)))
    out = []
    for name, p, r in rows:
        out.append({"problem": name, "P": p, "p": r.p, "cov": r.cov, "interval": r.interval,
                    "cov_au_beck": r.cov_au_beck, "runs": r.runs, "reached": r.reached,
                    "covered": r.interval[0] <= p <= r.interval[1]})
    return out


def _repeat(name: str, f, d: int, x: float, p: float, seeds: int, noise: bool,
            **kw) -> dict:
    """``seeds`` runs of subset simulation (seeds 0, 1, …): coverage of the stated interval and
    of Au & Beck's, the spread of p̂/P (the actual CoV), the mean stated CoVs and runs."""
    t0 = time.perf_counter()
    est, covs, ab, runs, hit, hit_ab, reached = [], [], [], [], 0, 0, 0
    for s in range(seeds):
        r = rare.subset_simulation(f, d, seed=s, threshold=x, noise=noise, **kw)
        est.append(r.p / p)
        covs.append(r.cov)
        ab.append(r.cov_au_beck)
        runs.append(r.runs)
        reached += r.reached
        hit += r.interval[0] <= p <= r.interval[1]
        lo, hi = r.interval_au_beck
        hit_ab += lo <= p <= hi
    e = np.array(est)
    return {"problem": name, "method": "marv", "N": kw.get("n_per_level", rare.DEFAULT_N),
            "max_runs": kw.get("max_runs"), "seeds": seeds, "coverage": hit / seeds,
            "coverage_au_beck": hit_ab / seeds, "mean_ratio": float(e.mean()),
            "actual_cov": float(e.std(ddof=1)), "stated_cov": float(np.mean(covs)),
            "au_beck_cov": float(np.mean(ab)), "runs_mean": float(np.mean(runs)),
            "runs_max": int(np.max(runs)), "reached": reached / seeds,
            "seconds": round(time.perf_counter() - t0, 1)}


def coverage(seeds: int) -> list[dict]:
    """The coverage rows of the exact problems (their N as given)."""
    probs = [("linear, 10 dims, β = 3", 500, linear(3.0, 10)[0], 10, 3.0, stats.norm.sf(3.0),
              False),
             ("linear, 10 dims, β = 4", 1000, linear(4.0, 10)[0], 10, 4.0, stats.norm.sf(4.0),
              False),
             ("linear, 100 dims, β = 5", 1000, linear(5.0, 100)[0], 100, 5.0,
              stats.norm.sf(5.0), False),
             ("series system, k = 7", 1000, series_system(7.0), 2, 0.0,
              series_system_reference(7.0), False),
             ("u₁ + ω > 3√2, ω the per-run noise", 500,
              lambda u, nz: u[:, 0] + _noise_fast(nz), 2, 3.0 * math.sqrt(2),
              stats.norm.sf(3.0), True),
             # the single runs' problems at the default N, over seeds
             ("linear, 20 dims, β = 2", rare.DEFAULT_N, linear(2.0, 20)[0], 20, 2.0,
              stats.norm.sf(2.0), False),
             ("linear, 20 dims, β = 4", rare.DEFAULT_N, linear(4.0, 20)[0], 20, 4.0,
              stats.norm.sf(4.0), False),
             ("6 uniform inputs, Σx > 5.2", rare.DEFAULT_N,
              lambda u, _n: special.ndtr(u).sum(axis=1), 6, 5.2, irwin_hall_sf(5.2, 6), False),
             ("u₁ + ω > 3.5√2, ω the per-run noise", rare.DEFAULT_N,
              lambda u, nz: u[:, 0] + _noise_fast(nz), 2, 3.5 * math.sqrt(2),
              stats.norm.sf(3.5), True)]
    return [_repeat(name, f, d, x, p, seeds, noise, n_per_level=n)
            for name, n, f, d, x, p, noise in probs]


def depth(seeds: int, dim: int = 266) -> list[dict]:
    """The depth rows: y = √(1 − c²)aᵀu + cω in ``dim`` dimensions (benchmarks/rare_analogue.py;
    c = 0: the linear problem, c = 0.4: the campaign's analogue with held noise) at P = 10⁻⁴
    (N = 1 250, ≤ 5 000 runs) and 10⁻⁶ (N = 2 700, ≤ 15 000 runs)."""
    out = []
    for p, (n, cap) in DEPTH_N.items():
        for c in (0.0, 0.4):
            name = (f"linear, {dim} dims, P = {p:.0e}" if c == 0 else
                    f"analogue c = {c:g} (held noise), {dim} dims, P = {p:.0e}")
            out.append(_repeat(name, analogue(dim, c), dim, float(stats.norm.isf(p)), p, seeds,
                               c != 0, n_per_level=n, max_runs=cap))
    return out


def openturns_rows(seeds: int, dim: int = 266) -> list[dict]:
    """OpenTURNS' ``SubsetSampling`` (its defaults: p0 = 0.1, proposal range 2, its own Au & Beck
    CoV) on the noise-free depth problems, the linear series and the series system, at the same
    budget: its levels cost N each (not N − seeds), so N = budget / (the levels P needs + 1), the
    runs it took are reported. Its stated interval is its normal one, p̂(1 ± 1.96 CoV). Empty
    where OpenTURNS is not installed."""
    try:
        import openturns as ot
    except ImportError:
        return []
    ot.Log.Show(ot.Log.NONE)

    def problem(f, d, x):
        fn = ot.PythonFunction(d, 1, func_sample=lambda X: np.asarray(f(np.asarray(X), None))
                               [:, None])
        y = ot.CompositeRandomVector(fn, ot.RandomVector(ot.Normal(d)))
        return ot.ThresholdEvent(y, ot.Greater(), x), fn

    probs = [(f"linear, {dim} dims, P = {p:.0e}", linear(0.0, dim)[0], dim,
              float(stats.norm.isf(p)), p, cap) for p, (_, cap) in DEPTH_N.items()]
    probs += [("linear, 20 dims, β = 4", linear(4.0, 20)[0], 20, 4.0, stats.norm.sf(4.0), 5750),
              ("series system, k = 7", series_system(7.0), 2, 0.0, series_system_reference(7.0),
               3500)]
    out = []
    for name, f, d, x, p, budget in probs:
        levels = math.ceil(-math.log10(p)) + 1
        n = budget // levels
        t0 = time.perf_counter()
        est, covs, runs, hit = [], [], [], 0
        for s in range(seeds):
            ot.RandomGenerator.SetSeed(s)
            event, fn = problem(f, d, x)
            algo = ot.SubsetSampling(event)
            algo.setMaximumOuterSampling(n)
            algo.setBlockSize(1)
            algo.run()
            r = algo.getResult()
            ph, cv = r.getProbabilityEstimate(), r.getCoefficientOfVariation()
            est.append(ph / p)
            covs.append(cv)
            runs.append(fn.getEvaluationCallsNumber())
            hit += ph * (1 - rare.Z95 * cv) <= p <= ph * (1 + rare.Z95 * cv)
        e = np.array(est)
        out.append({"problem": name, "method": f"OpenTURNS {ot.__version__} SubsetSampling",
                    "N": n, "max_runs": budget, "seeds": seeds, "coverage": hit / seeds,
                    "coverage_au_beck": math.nan, "mean_ratio": float(e.mean()),
                    "actual_cov": float(e.std(ddof=1)), "stated_cov": float(np.mean(covs)),
                    "au_beck_cov": math.nan, "runs_mean": float(np.mean(runs)),
                    "runs_max": int(np.max(runs)), "reached": 1.0,
                    "seconds": round(time.perf_counter() - t0, 1)})
    return out


def _table(rows: list[dict]) -> None:
    print("| problem | estimator | N | seeds | runs (mean, max) | actual CoV | stated CoV "
          "| coverage (stated 95 %) | Au & Beck's CoV | its coverage | mean p̂ / P |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        ab = ("–" if math.isnan(r["au_beck_cov"]) else f"{r['au_beck_cov']:.3f}")
        abc = ("–" if math.isnan(r["coverage_au_beck"]) else
               f"{100 * r['coverage_au_beck']:.1f} %")
        print(f"| {r['problem']} | {r['method']} | {r['N']} | {r['seeds']} "
              f"| {r['runs_mean']:.0f}, {r['runs_max']} | {r['actual_cov']:.3f} "
              f"| {r['stated_cov']:.3f} | {100 * r['coverage']:.1f} % | {ab} | {abc} "
              f"| {r['mean_ratio']:.3f} |", flush=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=200)
    ap.add_argument("--depth-seeds", type=int, default=1000)
    ap.add_argument("--ot-seeds", type=int, default=100)
    ap.add_argument("--only", default="single,coverage,depth,openturns")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    parts = a.only.split(",")
    out: dict = {}
    if "single" in parts:
        out["single"] = single = single_runs()
        print("| problem | exact P | p̂ | CoV | 95 % interval | Au & Beck's CoV | model runs "
              "| covered |")
        print("|---|---|---|---|---|---|---|---|")
        for r in single:
            lo, hi = r["interval"]
            print(f"| {r['problem']} | {r['P']:.4g} | {r['p']:.3g} | {r['cov']:.3f} "
                  f"| [{lo:.3g}, {hi:.3g}] | {r['cov_au_beck']:.3f} | {r['runs']} "
                  f"| {'yes' if r['covered'] else 'no'} |", flush=True)
        print()
    for part, fn, n in (("coverage", coverage, a.seeds), ("depth", depth, a.depth_seeds),
                        ("openturns", openturns_rows, a.ot_seeds)):
        if part in parts:
            out[part] = rows = fn(n)
            if rows:
                _table(rows)
            else:
                print(f"({part}: OpenTURNS is not installed: pip install -e '.[bench]')")
            print()
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1, default=float)


if __name__ == "__main__":
    main()
