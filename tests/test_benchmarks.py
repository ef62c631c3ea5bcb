"""The correctness guard of the issue-6 benchmark (not a timing test): the NumPy and Numba
baselines integrate the same equations as the engine, so on a tiny batch over a short run their
final states agree with the engine's to 1e-9 (scale-relative, float64), and so do their running
metrics; the diffrax RK4 tableau is the classical one. Cost: one engine compile (≈ 5–10 s) and
the serial Numba kernel's compile (≈ 12 s), the JAX component-form prototype's (≈ 10 s)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the benchmarks package

import jax

import marv_jax  # noqa: F401  (float64)
from benchmarks import _equations as eq
from benchmarks import baselines_numpy, engine_variants, scenario
from marv_jax.model.columns import AIR_COLUMNS, METRIC_COLUMNS

N = 4  # the campaign pads to its 8 lanes; the engine check uses the first 4 of them
STEPS = 200  # 0.2 s: the servo, TLC, wind and the density model are all active
TOL = 1e-9  # measured: ≈ 1e-15 after 200 steps, ≈ 4e-12 after the full 3000


def _rel(x, ref):
    scale = np.max(np.abs(ref), axis=0)
    return float(np.max(np.abs(x - ref) / np.where(scale > 0, scale, 1.0)))


@pytest.fixture(scope="module")
def engine():
    # trigger at 190 kPa so that the latch fires inside the 200 steps for most samples
    pl = scenario.plant(steps=STEPS, extra=("command.trigger_q_pa=190000",))
    kernel, _ = engine_variants.variant_kernel(pl, 8)  # simulate.run's body, returning x_final
    m, s, x = jax.device_get(kernel(scenario.host_params(pl, 8)))
    x = np.concatenate([np.asarray(a).reshape(8, -1) for a in jax.tree_util.tree_leaves(x)], 1)
    return pl, x[:N], {k: np.asarray(v)[:N] for k, v in m.items()}, np.asarray(s)[:N]


def _check(run, engine):
    pl, x_ref, m_ref, s_ref = engine
    x, _d, m, s = run(scenario.host_params(pl, N), N)
    assert _rel(x.T, x_ref) < TOL
    assert np.array_equal(s, s_ref)
    assert np.isfinite(m_ref["command_time_s"]).any()  # the latch fired for some samples
    # The baselines predate the onset, air-summary and hand-over columns (docs/model.md §10a,
    # §3e); every metric they do compute must agree, and they must compute every one of
    # METRIC_COLUMNS but those.
    later = {"onset_s", "capture_end_s", "handover_q_pa", "handover_roll_rate_dps",
             "peak_mass_force_n", "peak_mass_power_w", "drive_limit_time_s"}
    assert set(METRIC_COLUMNS) - later <= set(m)
    for k, ref in m_ref.items():
        if k not in m and k in (*AIR_COLUMNS, "onset_cause_code", *later):
            continue
        got = np.asarray(m[k])
        assert np.array_equal(np.isnan(got), np.isnan(ref)), k
        ok = ~np.isnan(ref)
        np.testing.assert_allclose(got[ok], ref[ok], rtol=TOL, atol=1e-12, err_msg=k)


@pytest.mark.slow
def test_numpy_baseline_matches_engine(engine):
    _check(baselines_numpy.run, engine)


def test_numba_baseline_matches_engine(engine):
    baselines_numba = pytest.importorskip("benchmarks.baselines_numba")
    # The serial build of the same njit model functions: half the compile time of the prange
    # kernel (≈ 12 s against ≈ 21 s here); the benchmark's own check covers the prange kernel.
    baselines_numba.compile_kernel(parallel=False)
    _check(baselines_numba.run, engine)


def test_parameter_table_covers_the_model():
    pl = scenario.plant(steps=STEPS)
    rows = baselines_numpy.param_table(scenario.host_params(pl, 3), 3)
    assert rows.shape == (eq.NP, 3) and np.all(np.isfinite(rows))
    varying = {i for i in range(eq.NP) if not np.all(rows[i] == rows[i, 0])}
    assert varying == {eq.P_CYA, eq.P_DENSITY, eq.P_WSCALE, eq.P_WAZ}  # plant only, not model


def test_diffrax_tableau_is_classical_rk4():
    bd = pytest.importorskip("benchmarks.baselines_diffrax")
    tab = bd.RK4.tableau
    np.testing.assert_array_equal(tab.c, [0.5, 0.5, 1.0])
    np.testing.assert_allclose(tab.b_sol, [1 / 6, 1 / 3, 1 / 3, 1 / 6])
    assert [list(a) for a in tab.a_lower] == [[0.5], [0.0, 0.5], [0.0, 0.0, 1.0]]


def test_scale_section_is_replaced_in_place_and_extrapolates_linearly(tmp_path):
    """benchmarks.scale writes its RESULTS.md section between markers (the throughput
    benchmark keeps it) and extrapolates the 10⁶ × 10 s campaign from the per-step rate."""
    from benchmarks import scale

    row = dict(samples=10_000, steps=1000, rows=10_000, histories=100, compile_s=7.0,
               run_s=20.0, histories_s=1.0, wall_s=30.0, peak_rss_mb=900.0,
               us_per_sample_step=2.0)
    big = dict(row, samples=1_000_000, steps=20, rows=1_000_000, peak_rss_mb=1500.0)
    text = scale.markdown([row, big], "test machine")
    # 10⁶ samples × 10 000 steps × 2 µs = 2·10⁴ s ≈ 5.6 h
    assert "≈ 5.6 h" in text and "1500 MB" in text
    path = tmp_path / "RESULTS.md"
    path.write_text("# head\n\nkept above\n")
    scale.write_results_section(text, path)
    scale.write_results_section(text.replace("test machine", "other machine"), path)
    out = path.read_text()
    assert out.startswith("# head\n\nkept above\n")
    assert out.count(scale.BEGIN) == 1 and "other machine" in out and "test machine" not in out


def test_throughput_rewrites_only_its_generated_head():
    """A throughput run replaces the generated head of RESULTS.md and keeps every section after
    it: the other benchmarks' marked sections and the dated sections written by hand (it once
    rewrote the whole file and would have dropped them)."""
    from benchmarks import scale, throughput

    old = ("# old head\n\nold table\n\n" + scale.BEGIN + "\nscale rows\n" + scale.END
           + "\n\n## 2026-12-17 — a dated section by hand\n\nkept\n")
    new = throughput.keep_rest("# new head\n\nnew table\n", old)
    assert new.startswith("# new head\n\nnew table\n\n" + scale.BEGIN)
    assert "old table" not in new and "scale rows" in new and new.endswith("kept\n")
    assert throughput.keep_rest("# first run\n", "") == "# first run\n"


@pytest.mark.slow
def test_component_form_prototype_matches_engine(engine):
    """benchmarks.baselines_jax_soa: the same equations in JAX with marv_jax.numerics.trig (one
    compile,
    ≈ 10 s)."""
    from benchmarks import baselines_jax_soa

    _check(lambda pb, n: baselines_jax_soa.run(pb, n)[:4], engine)


def test_targets_take_the_median_of_the_interleaved_rounds():
    from benchmarks import report

    def r(impl, prec, sps, k=None):
        row = {"impl": impl, "precision": prec, "n": 10_000, "sample_steps_per_s": sps,
               "compile_s": 5.0, "load_average": [1.0, 1.0, 1.0]}
        return row if k is None else {**row, "round": k}

    table = [r("engine", "float64", 1.0e6), r("numba", "float64", 2.0e6),
             r("engine", "float32", 3.0e6)]  # one-off ratios 0.5× and 1.5×
    rounds = [r("engine", "float64", e, k) for k, e in enumerate((1.0e6, 1.6e6, 1.2e6))]
    rounds += [r("numba", "float64", 1.0e6, k) for k in range(3)]
    rounds += [r("engine", "float32", 3.1e6, k) for k in range(3)]
    ratios = report.round_ratios({"rounds": rounds})
    np.testing.assert_allclose(ratios["float64"], [1.0, 1.6, 1.2])
    np.testing.assert_allclose(ratios["float32"], [3.1, 3.1, 3.1])
    rows = "\n".join(report.targets_section({"rows": table, "rounds": rounds})).splitlines()
    f64 = next(x for x in rows if "float64, N = 10⁴" in x)
    assert ("1.20× (median of 3 interleaved rounds, 1.00–1.60; throughput table 0.50×) "
            "| missed") in f64
    f32 = next(x for x in rows if "float32 / Numba" in x)
    assert "3.10× (median of 3" in f32 and f32.endswith("| met |")
    # without rounds the table's own ratios decide
    rows = "\n".join(report.targets_section({"rows": table})).splitlines()
    assert any("| 0.50× | missed" in x for x in rows)


_BLOCK_STACK = """
import sys
class Block:  # the GPU machine has no campaign stack: the script must not need it
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('pydantic', 'pydantic_core', 'yaml', 'tqdm', 'SALib'):
            raise ImportError('blocked ' + name)
sys.meta_path.insert(0, Block())
sys.argv[1:] = {argv!r}
import runpy
runpy.run_path({script!r}, run_name='__main__')
"""


@pytest.mark.slow
def test_gpu_bench_quick_mode_runs_without_pydantic(tmp_path):
    """benchmarks/gpu.sh's helper in its CPU dry run (one float64 kernel of 8 samples × 10 steps,
    one compile, ≈ 5–10 s): the plant prepared here, the run in a process that cannot import
    pydantic or PyYAML; the numbers are finite and positive, the files written."""
    import json
    import os
    import subprocess

    from benchmarks import gpu_bench

    plant = tmp_path / "plant.pkl"
    gpu_bench.prepare(plant)
    argv = ["--quick", "--precisions", "float64", "--plant", str(plant), "--out", str(tmp_path)]
    code = _BLOCK_STACK.format(argv=argv, script=str(Path(gpu_bench.__file__)))
    env = {k: v for k, v in os.environ.items() if k != "OUT"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "sample-steps/s" in proc.stdout and "quick mode" in proc.stdout
    res = json.loads((tmp_path / "gpu_bench.json").read_text())
    assert res["quick"] and (tmp_path / "gpu_bench.md").exists()
    assert [r["what"] for r in res["rows"]] == ["throughput", "main job sweep"]
    for r in res["rows"]:
        assert r["precision"] == "float64" and r["samples_run"] == 8 and r["steps"] == 10
        assert np.isfinite(r["sample_steps_per_s"]) and r["sample_steps_per_s"] > 0
        assert r["wall_s"] > 0 and r["finite_overshoot_fraction"] >= 0
    assert res["rows"][1]["compile_s"] == 0.0  # the sweep reuses the throughput kernel


def test_gpu_plant_file_is_current():
    """The committed plant (benchmarks/gpu_plant.pkl, what gpu.sh runs where pydantic is
    missing) is the one `--prepare` writes from the current campaign and model."""
    import pickle

    from benchmarks import gpu_bench

    got = pickle.loads(gpu_bench.PLANT_FILE.read_bytes())
    assert got["format"] == gpu_bench.FORMAT
    from marv_jax.engine import kernel
    from marv_jax.scenario import config
    from marv_jax.store import layout

    c = config.load_campaign(gpu_bench.CAMPAIGN, [])
    assert got["config_hash"] == layout.config_hash(c), "re-run --prepare"
    want = kernel.Plant(c)
    assert (jax.tree_util.tree_structure(got["plants"]["float64"]["nominal"])
            == jax.tree_util.tree_structure(want.nominal)), "re-run --prepare"


def test_hlo_thunks_counts_a_loops_work():
    """benchmarks.hlo_thunks on a compiled scan: one loop whose body holds the step's fusions;
    a step with more independent outputs has more thunks in its loop."""
    import jax.numpy as jnp

    from benchmarks import hlo_thunks

    def program(n_outputs):
        def f(x):
            def marv_step(c, _):
                return tuple(jnp.sin(c[0] * (k + 1)) + c[k] for k in range(n_outputs)), None
            return jax.lax.scan(marv_step, (x,) * n_outputs, None, length=10)[0]
        return jax.jit(f).lower(jnp.ones(128)).compile().as_text()

    one, four = program(1), program(4)
    (loop,) = hlo_thunks.loop_bodies(one)
    assert loop["fusions"] >= 1
    assert sum(hlo_thunks.attribute(four).values()) > sum(hlo_thunks.attribute(one).values())
