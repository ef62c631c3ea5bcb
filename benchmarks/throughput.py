"""Issue 6: throughput of the engine against NumPy, Numba, diffrax and SciPy, one sitting.

    python -m benchmarks.throughput [--quick] [--sizes 1,100,10000,100000]

Runs the scenario of ``benchmarks/scenario.py`` (paper_nominal closed loop, trimmed start at
36 km, 200 kPa trigger, 3 s = 3000 RK4 steps of 1 ms, four dispersed parameters) through

1. the engine as ``marv run`` uses it: ``marv_jax.engine.campaign``'s compiled kernel (``Problem``,
   ``get_kernel``) on one XLA host device per core, swept over the samples in chunks of
   ``CHUNK`` (the campaign default, 1024;
   chunk k+1 dispatched before k is fetched), float64 and float32;
2. NumPy, batch-vectorised (``baselines_numpy``); 3. Numba ``prange`` over samples, 2 threads
   (``baselines_numba``); 4. diffrax, constant 1 ms step, classical RK4 tableau, vmapped, on
   ``simulate.vector_field`` (``baselines_diffrax``); 5. SciPy ``solve_ivp`` DOP853 per sample
   (``baselines_scipy``); 6. a prototype, not a baseline: the same equations in component
   form (``_equations.py``) in JAX with ``marv_jax.numerics.trig``, on every core
   (``baselines_jax_soa``), which measures what the engine's (B, 3)-array layout costs.

Each implementation runs in its own subprocess (its peak RSS is that process's VmHWM after the
row, sizes in increasing order), and before its first timing checks its final states against
the engine's on ``N_CHECK`` samples over the full 3000 steps. Writes
``benchmarks/results.json`` (the list of rows), ``benchmarks/summary.json`` (checks, cost
analysis, float32 differences, machine) and ``benchmarks/RESULTS.md`` (with the speed-up
study of ``benchmarks/explore.py`` when its ``explore.json`` exists). After the table,
``ROUNDS`` interleaved rounds (``--rounds``) time the engine (float64), Numba and the engine
(float32) back to back at N = 10⁴; the targets' ratios are the median over the rounds, since
the machine's speed drifts between the table's rows. ``--quick``: only N = 10⁴ for the engine
(float64, float32), Numba and the prototype, no rounds.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import report

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
N_CHECK = 8  # samples of the correctness checks (a multiple of the campaign's LANES)
CHUNK = 1024  # marv run's default chunk_size
TOL_STATE = 1e-9  # engine vs NumPy / Numba / diffrax, float64, scale-relative
TOL_SCIPY = 1e-5  # engine (RK4, 1 ms) vs DOP853 at 1e-10: the engine's truncation error
SIZES = (1, 100, 10_000, 100_000)
LARGE = 10_000  # from this N on, timings use the first LARGE_STEPS steps of the run
LARGE_STEPS = 100
IMPL_MAX_N = {"engine": 10**9, "numba": 10**9, "numpy": 10_000, "diffrax": 10_000,
              "jax_soa": 10**9}
SMALL_STEPS = {"engine": 3000, "numba": 3000, "numpy": 300, "diffrax": 3000, "jax_soa": 3000}
SCIPY_SAMPLES = 2
# The headline ratios come from interleaved rounds: the machine's speed drifts by tens of
# percent over minutes, so one engine run and one Numba run a minute apart can disagree by
# that much. Each round runs the engine (float64), Numba and the engine (float32) back to back
# at N = 10⁴ in fresh processes (timing only); the targets use the median of the per-round ratios.
ROUNDS = 3  # what a round runs: benchmarks.report.ROUND_KEYS
METRICS = ("overshoot_deg", "overshoot_pct", "rise_time_s", "settling_time_s",
           "steady_state_error_deg", "final_error_deg", "max_tracking_error_deg",
           "peak_mass_offset_m", "peak_mass_rate_mps", "saturation_time_s", "rate_limit_time_s",
           "max_alpha_deg", "max_beta_deg", "max_q_pa", "min_alt_m", "command_time_s",
           "status_time_s")


def steps_for(impl: str, n: int) -> int:
    return LARGE_STEPS if n >= LARGE else SMALL_STEPS[impl]


# --- process and machine facts -----------------------------------------------------------------

def peak_rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def machine() -> dict:
    info = {"python": platform.python_version(), "cores": os.cpu_count()}
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("Model name", "CPU(s)", "Thread(s) per core", "Core(s) per socket",
                               "L2 cache", "L3 cache", "Flags"):
                info[key.strip()] = value.strip()
        flags = info.pop("Flags", "")
        info["avx512f"] = "avx512f" in flags.split()
    except (OSError, subprocess.CalledProcessError):
        info["Model name"] = platform.processor()
    mem = Path("/proc/meminfo").read_text().splitlines()[0].split()
    info["memory_gb"] = round(int(mem[1]) / 2**20, 1)
    import diffrax
    import jax
    import numba
    import scipy

    info.update(jax=jax.__version__, numpy=np.__version__, numba=numba.__version__,
                diffrax=diffrax.__version__, scipy=scipy.__version__)
    return info


def load_average() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def timed(fn, min_total: float = 4.0, max_reps: int = 5):
    """Run ``fn`` once (or up to ``max_reps`` times while the total is under ``min_total`` s);
    → (best wall s, CPU s of that run, last result). Best of several: this machine's speed
    wanders by tens of percent within a minute, and one slow repetition of a 1 s row once made
    the engine/Numba ratio look twice what the neighbouring rows said (2026-12-16)."""
    best, best_cpu, out, total, reps = np.inf, np.nan, None, 0.0, 0
    while reps < max_reps and (reps == 0 or total < min_total):
        c0, t0 = os.times(), time.perf_counter()
        out = fn()
        wall, c1 = time.perf_counter() - t0, os.times()
        cpu = (c1.user - c0.user) + (c1.system - c0.system)
        if wall < best:
            best, best_cpu = wall, cpu
        total += wall
        reps += 1
    return best, best_cpu, out


def matmul_peak() -> dict:
    """float64 matmul GFLOP/s on this machine (best of NumPy's BLAS and XLA's), n = 4096."""
    import jax
    import jax.numpy as jnp

    n = 4096
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((n, n)), rng.standard_normal((n, n))
    out = {}
    t, _, _ = timed(lambda: a @ b, min_total=3.0, max_reps=3)
    out["numpy_gflops"] = 2 * n**3 / t / 1e9
    ja, jb = jnp.asarray(a), jnp.asarray(b)
    f = jax.jit(jnp.matmul)
    f(ja, jb).block_until_ready()
    t, _, _ = timed(lambda: f(ja, jb).block_until_ready(), min_total=3.0, max_reps=3)
    out["jax_gflops"] = 2 * n**3 / t / 1e9
    out["peak_gflops"] = max(out["numpy_gflops"], out["jax_gflops"])
    return out


def cost_per_step(precision: str, batch: int = 1024) -> dict:
    """XLA cost analysis of one engine step (the 4 RK4 stages unrolled, so each is counted, then
    post_step) per sample: flops, transcendentals, bytes accessed."""
    import jax
    import jax.numpy as jnp

    from benchmarks import scenario
    from marv_jax.model import simulate
    from marv_jax.numerics import integrate

    pl = scenario.plant(precision=precision)
    pb = scenario.host_params(pl, batch)
    dtype = pl.dtype
    x0 = simulate.initial_state(pl.nominal, dtype)
    d0 = simulate.initial_discrete(pl.nominal, dtype)
    rng = np.random.default_rng(1)
    xb = jax.tree_util.tree_map(
        lambda a: jnp.asarray(np.asarray(a)[None] * (1 + 1e-3 * rng.standard_normal(
            (batch,) + np.shape(a))), dtype), x0)
    db = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (batch,) + jnp.shape(a)), d0)

    def step(p, x, d):
        t = jnp.asarray(0.5, dtype)
        x_next, out = integrate.rk4_step(simulate.vector_field, p, x, t,
                                         jnp.asarray(p.dt_s, dtype), d, stage_unroll=4)
        return simulate.post_step(p, x, x_next, out, d, t)

    def field(p, x, d):
        return simulate.vector_field(p, x, jnp.asarray(0.5, dtype), d)[0]

    res = {}
    import contextlib

    # as kernel.get_kernel: a float32 kernel is traced with 64-bit types off
    x64 = jax.enable_x64(False) if precision == "float32" else contextlib.nullcontext()
    parts = (("step", step), ("vector_field", field)) if precision == "float64" else (
        ("step", step),)
    for name, fn in parts:
        with x64:
            compiled = jax.jit(jax.vmap(fn, in_axes=(pl.in_axes, 0, 0))).lower(
                pb, xb, db).compile()
        ca = compiled.cost_analysis()
        ca = ca[0] if isinstance(ca, list) else ca
        res[name] = {k: float(ca.get(k, np.nan)) / batch
                     for k in ("flops", "transcendentals", "bytes accessed")}
        if name == "vector_field":
            txt = compiled.as_text()
            ops = {}
            for op in ("sine", "cosine", "tan", "atan2", "log", "exponential", "sqrt", "divide",
                       "dot", "gather"):
                ops[op] = txt.count(f" {op}(")
            res[name]["hlo_ops"] = ops
    return res


# --- workers (one subprocess per implementation) -----------------------------------------------

def _save(path, **arrays):
    np.savez(path, **{k: np.asarray(v) for k, v in arrays.items()})


def _state_error(x, ref) -> float:
    """max over samples and components of |x − ref| / max_samples |ref_i| (0-components: abs)."""
    scale = np.max(np.abs(ref), axis=0)
    return float(np.max(np.abs(x - ref) / np.where(scale > 0, scale, 1.0)))


def _metric_error(a: dict, b: dict) -> float:
    worst = 0.0
    for k in METRICS:
        x, y = np.asarray(a[k], float), np.asarray(b[k], float)
        if not np.array_equal(np.isnan(x), np.isnan(y)):
            return np.inf
        ok = ~np.isnan(x)
        if ok.any():
            worst = max(worst, float(np.max(np.abs(x[ok] - y[ok]) /
                                            np.maximum(np.abs(y[ok]), 1e-12))))
    return worst


def worker(impl: str, precision: str, sizes: list[int], ref_path: str, out_path: str,
           check_first: bool = True) -> None:
    """Check, then time, one implementation; writes its rows (and metrics) as JSON/npz.
    ``check_first=False`` (the interleaved rounds): the engine skips its check, which
    compiles a kernel of its own; the other checks cost little and stay."""
    import jax

    from benchmarks import scenario

    rss0 = peak_rss_mb()
    ref = np.load(ref_path)
    rows, check, extra = [], {}, {}

    def row(n, steps, wall, cpu, compile_s, **kw):
        r = {"impl": impl, "precision": precision, "n": int(n), "steps": int(steps),
             "sample_steps_per_s": n * steps / wall, "wall_s": wall, "cpu_s": cpu,
             "compile_s": compile_s, "peak_rss_mb": round(peak_rss_mb(), 1),
             "load_average": load_average()}
        r.update(kw)
        rows.append(r)
        print(json.dumps(r), flush=True)

    if impl == "engine" and check_first:
        pl_check = scenario.plant(precision=precision)
        kern = scenario.sweep_kernel(pl_check, N_CHECK)
        m, s = scenario.sweep(pl_check, kern, N_CHECK, N_CHECK)
        ref_m = {k: ref["m_" + k] for k in METRICS}
        check = {"what": "campaign kernel metrics vs the history-path engine (float64)",
                 "max_rel_metric_diff": _metric_error(m, ref_m),
                 "status_equal": bool(np.array_equal(s, ref["status"]))}
        if precision == "float64":
            check["passed"] = check["max_rel_metric_diff"] == 0.0 and check["status_equal"]
        extra["check_metrics"] = m
        extra["check_status"] = s
    if impl == "engine":
        kernels = {}
        for n in sizes:
            steps = steps_for(impl, n)
            chunk = min(n, CHUNK)
            pl = scenario.plant(precision=precision, steps=steps)
            key = (steps, chunk)
            compile_s = 0.0
            if key not in kernels:
                kernels[key] = scenario.sweep_kernel(pl, chunk)
                compile_s = kernels[key].compile_s
            kern = kernels[key]
            scenario.sweep(pl, kern, min(n, chunk), chunk)  # warm-up (first-call overhead)
            wall, cpu, (m, s) = timed(lambda pl=pl, kern=kern, n=n, chunk=chunk: scenario.sweep(
                pl, kern, n, chunk))
            row(n, steps, wall, cpu, compile_s or kern.compile_s, chunk=chunk,
                kernel_batch=kern.batch, compile_reused=not compile_s)
            if steps == scenario.FULL_STEPS:
                extra[f"metrics_{n}"] = m
                extra[f"status_{n}"] = s
    elif impl in ("numpy", "numba"):
        from benchmarks import baselines_numba, baselines_numpy

        mod = baselines_numpy if impl == "numpy" else baselines_numba
        compile_s = 0.0
        if impl == "numba":
            baselines_numba.set_threads(min(2, os.cpu_count() or 1))
            compile_s = baselines_numba.compile_kernel()
        pl = scenario.plant()
        x, d, m, s = mod.run(scenario.host_params(pl, N_CHECK), N_CHECK)
        ref_m = {k: ref["m_" + k] for k in METRICS}
        err = _state_error(x.T, ref["x"])
        check = {"what": "final state vs engine, float64", "max_rel_state_diff": err,
                 "max_rel_metric_diff": _metric_error(m, ref_m),
                 "status_equal": bool(np.array_equal(s, ref["status"])),
                 "passed": err <= TOL_STATE}
        for n in sizes:
            steps = steps_for(impl, n)
            pb = scenario.host_params(pl, n)
            prep = baselines_numba.prepare(pb, n) if impl == "numba" else None

            def go(pb=pb, n=n, steps=steps, prep=prep):
                if impl == "numba":
                    return mod.run(pb, n, n_steps=steps, prepared=prep)
                return mod.run(pb, n, n_steps=steps)

            wall, cpu, _ = timed(go)
            row(n, steps, wall, cpu, compile_s,
                threads=baselines_numba.numba.get_num_threads() if impl == "numba" else 1)
    elif impl == "jax_soa":
        from benchmarks import baselines_jax_soa as bj
        from benchmarks import baselines_numpy
        from marv_jax.engine import kernel
        pl = scenario.plant()
        x, d, m, s, _ = bj.run(scenario.host_params(pl, N_CHECK), N_CHECK)
        err = _state_error(x.T, ref["x"])
        check = {"what": "final state vs engine, float64", "max_rel_state_diff": err,
                 "max_rel_metric_diff": _metric_error(m, {k: ref["m_" + k] for k in METRICS}),
                 "status_equal": bool(np.array_equal(s, ref["status"])),
                 "passed": err <= TOL_STATE}
        kernels = {}
        for n in sizes:
            steps = steps_for(impl, n)
            chunk = min(n, bj.CHUNK)
            pl = scenario.plant(steps=steps)
            key = (steps, chunk)
            compile_s = 0.0
            if key not in kernels:
                warm = scenario.host_params(pl, chunk)
                kernels[key] = bj.kernel(baselines_numpy.param_table(warm, chunk), steps,
                                         scenario.DT,
                                         kernel.kernel_batch(chunk, len(jax.devices())))
                compile_s = kernels[key][3]
                bj.run(warm, chunk, n_steps=steps, chunk=chunk, compiled=kernels[key])
            pb = scenario.host_params(pl, n)
            wall, cpu, _ = timed(lambda pb=pb, n=n, steps=steps, chunk=chunk, key=key: bj.run(
                pb, n, n_steps=steps, chunk=chunk, compiled=kernels[key]))
            row(n, steps, wall, cpu, compile_s or kernels[key][3], chunk=chunk)
    elif impl == "diffrax":
        from benchmarks import baselines_diffrax as bd

        pl = scenario.plant(extra=bd.TIME_TRIGGER)
        c, compile_s = bd.kernel(pl, N_CHECK)
        x = bd.flat(c(jax.device_put(scenario.host_params(pl, N_CHECK))))
        err = _state_error(x, ref["x_time"])
        check = {"what": "final continuous state vs engine, time trigger, float64",
                 "max_rel_state_diff": err, "passed": err <= TOL_STATE}
        for n in sizes:
            steps = steps_for(impl, n)
            pl = scenario.plant(extra=bd.TIME_TRIGGER, steps=steps)
            c, compile_s = bd.kernel(pl, n)
            pb = jax.device_put(scenario.host_params(pl, n))
            jax.block_until_ready(c(pb))
            wall, cpu, _ = timed(lambda c=c, pb=pb: jax.block_until_ready(c(pb)))
            row(n, steps, wall, cpu, compile_s)
    elif impl == "scipy":
        from benchmarks import baselines_diffrax as bd
        from benchmarks import baselines_scipy as bs

        pl = scenario.plant(extra=bd.TIME_TRIGGER)
        n = SCIPY_SAMPLES
        leaves = pl.leaves(scenario.values(pl, n))
        per = [[lf[i] for lf in leaves] for i in range(n)]
        c0 = os.times()
        x, per_sample, compile_s, nfev = bs.run(pl, per, scenario.FULL_STEPS * scenario.DT)
        c1 = os.times()
        err = _state_error(x, ref["x_time"][:n])
        check = {"what": f"final continuous state vs engine (RK4 1 ms), time trigger, DOP853 "
                         f"rtol=atol={bs.RTOL:g}",
                 "max_rel_state_diff": err, "passed": err <= TOL_SCIPY, "tolerance": TOL_SCIPY}
        cpu = ((c1.user - c0.user) + (c1.system - c0.system)) / n
        row(1, scenario.FULL_STEPS, per_sample, cpu, compile_s, samples_run=n, nfev=nfev,
            note="per-sample wall time of DOP853 over the 3 s run, as 3000 equivalent steps")
    else:
        raise ValueError(impl)
    check["rss_at_start_mb"] = round(rss0, 1)
    Path(out_path).write_text(json.dumps({"rows": rows, "check": check}, default=float))
    if extra:
        _save(out_path + ".npz", **{f"{k}__{mk}" if isinstance(v, dict) else k: vv
                                     for k, v in extra.items()
                                     for mk, vv in (v.items() if isinstance(v, dict)
                                                    else [("", v)])})


def run_worker(impl, precision, sizes, ref_path, env=None, timeout=600,
               check_first: bool = True) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / "out.json")
        cmd = [sys.executable, "-m", "benchmarks.throughput", "--worker", impl, "--precision",
               precision, "--sizes", ",".join(map(str, sizes)), "--ref", ref_path, "--out", out]
        if not check_first:
            cmd.append("--no-check")
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, env={**os.environ, **(env or {})},
                              capture_output=True, text=True, timeout=timeout)
        if proc.returncode != 0:
            raise RuntimeError(f"worker {impl}/{precision} failed:\n{proc.stderr[-4000:]}")
        res = json.loads(Path(out).read_text())
        npz = Path(out + ".npz")
        if npz.exists():
            with np.load(npz) as z:
                res["arrays"] = {k: z[k] for k in z.files}
        res["process_s"] = time.perf_counter() - t0
        print(f"  {impl:8s} {precision}: check {res['check'].get('passed')} "
              f"({res['process_s']:.0f} s)", flush=True)
        return res


def _metrics_of(arrays, prefix):
    return {k: arrays[f"{prefix}__{k}"] for k in METRICS if f"{prefix}__{k}" in arrays}


def references(path: str, with_time_trigger: bool = True) -> dict:
    """The engine's final states and metrics on the check samples (q trigger and time trigger)."""
    from benchmarks import baselines_diffrax as bd
    from benchmarks import scenario

    pl = scenario.plant()
    x, m, s = scenario.engine_final(pl, N_CHECK)
    x_time = x * np.nan
    if with_time_trigger:
        x_time, _, _ = scenario.engine_final(scenario.plant(extra=bd.TIME_TRIGGER), N_CHECK)
    _save(path, x=x, x_time=x_time, status=s, **{"m_" + k: m[k] for k in METRICS})
    return {"command_time_s": np.asarray(m["command_time_s"]).tolist(),
            "status": np.asarray(s).tolist()}


def float32_diffs(m32: dict, m64: dict, s32, s64) -> dict:
    out = {}
    for k in METRICS:
        a, b = np.asarray(m32[k], float), np.asarray(m64[k], float)
        both = ~np.isnan(a) & ~np.isnan(b)
        out[k] = {"max_abs_diff": float(np.max(np.abs(a[both] - b[both]))) if both.any()
                  else None,
                  "nan_mismatch": int(np.sum(np.isnan(a) != np.isnan(b)))}
    out["status_mismatch"] = int(np.sum(np.asarray(s32) != np.asarray(s64)))
    out["samples"] = int(np.asarray(s32).size)
    return out


# --- main --------------------------------------------------------------------------------------

def keep_rest(text: str, old: str) -> str:
    """RESULTS.md after a throughput run: this run's ``text`` in place of the generated head
    of ``old`` (everything before the first section another benchmark writes, ``scale.BEGIN``),
    and everything from there on kept as it was: the sections of ``benchmarks.scale``,
    ``benchmarks.environment_cost``, the cluster table and the dated sections written by hand.
    Without that marker (a new file), ``text`` alone."""
    from benchmarks import scale

    if scale.BEGIN not in old:
        return text
    return text.rstrip() + "\n\n" + old[old.index(scale.BEGIN):]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.throughput", description=__doc__)
    ap.add_argument("--quick", action="store_true",
                    help="only N = 10^4 for the engine (float64, float32) and Numba")
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)))
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--precision", default="float64", help=argparse.SUPPRESS)
    ap.add_argument("--ref", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--no-write", action="store_true", help="print only")
    ap.add_argument("--rounds", type=int, default=None,
                    help=f"interleaved engine/Numba rounds at N = 10⁴ for the headline ratios "
                         f"(default {ROUNDS}; 0 with --quick)")
    ap.add_argument("--no-check", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    sizes = sorted(int(s) for s in args.sizes.split(","))
    if args.worker:
        worker(args.worker, args.precision, sizes, args.ref, args.out,
               check_first=not args.no_check)
        return 0
    t_start = time.perf_counter()
    started = _dt.datetime.now().isoformat(timespec="seconds")
    load0 = load_average()
    if args.quick:
        sizes = [10_000]
        plan = [("engine", "float64"), ("engine", "float32"), ("numba", "float64"),
                ("jax_soa", "float64")]
    else:
        plan = [("engine", "float64"), ("engine", "float32"), ("numba", "float64"),
                ("numpy", "float64"), ("diffrax", "float64"), ("scipy", "float64"),
                ("jax_soa", "float64")]
    print(f"marv_jax benchmark (issue 6): sizes {sizes}, {'quick' if args.quick else 'full'}",
          flush=True)
    info = machine()
    print(f"  machine: {info.get('Model name')}, {info['cores']} cores, load {load0}", flush=True)
    results: dict = {"started": started, "quick": args.quick, "sizes": sizes, "machine": info,
                     "chunk": CHUNK,
                     "load_average_start": load0, "large_steps": LARGE_STEPS}
    with tempfile.TemporaryDirectory() as tmp:
        ref_path = str(Path(tmp) / "ref.npz")
        results["check_samples"] = references(ref_path, with_time_trigger=not args.quick)
        if not args.quick:
            results["matmul"] = matmul_peak()
            print(f"  matmul peak {results['matmul']['peak_gflops']:.1f} GFLOP/s", flush=True)
            results["cost"] = {p: cost_per_step(p) for p in ("float64", "float32")}
        workers = {}
        # The engine as `marv run` runs it: one XLA host device per core.
        env = {"XLA_FLAGS": f"--xla_force_host_platform_device_count={info['cores']}"}
        for impl, precision in plan:
            sz = [n for n in sizes if n <= IMPL_MAX_N.get(impl, 0)] if impl != "scipy" else [1]
            workers[(impl, precision)] = run_worker(impl, precision, sz, ref_path,
                                                    env=env if impl in ("engine", "jax_soa")
                                                    else None)
        n_rounds = args.rounds if args.rounds is not None else (0 if args.quick else ROUNDS)
        results["rounds"] = []
        for k in range(n_rounds):
            for impl, precision in report.ROUND_KEYS:
                w = run_worker(impl, precision, [LARGE], ref_path, check_first=False,
                               env=env if impl == "engine" else None)
                results["rounds"] += [{**r, "round": k} for r in w["rows"]]
    rows = [r for w in workers.values() for r in w["rows"]]
    results["rows"] = rows
    results["checks"] = {f"{i}/{p}": w["check"] for (i, p), w in workers.items()}
    # float32 vs float64 metrics on the same samples (full-length runs)
    e64, e32 = workers[("engine", "float64")], workers[("engine", "float32")]
    key = next((f"metrics_{n}" for n in sorted(sizes, reverse=True)
                if n < LARGE and f"metrics_{n}__overshoot_deg" in e32.get("arrays", {})),
               "check_metrics")
    status_key = key.replace("metrics", "status") if key != "check_metrics" else "check_status"
    results["float32_vs_float64"] = float32_diffs(
        _metrics_of(e32["arrays"], key), _metrics_of(e64["arrays"], key),
        e32["arrays"][status_key], e64["arrays"][status_key])
    results["float32_vs_float64"]["batch"] = key
    results["load_average_end"] = load_average()
    results["total_s"] = time.perf_counter() - t_start
    failed = [k for k, c in results["checks"].items() if c.get("passed") is False]
    results["all_checks_passed"] = not failed
    text = report.render(results, report.load_explore(HERE / "explore.json"))
    print(text)
    if not args.no_write:
        (HERE / "results.json").write_text(json.dumps(rows, indent=1, default=float))
        (HERE / "summary.json").write_text(json.dumps(
            {k: v for k, v in results.items() if k != "rows"}, indent=1, default=float))
        old = (HERE / "RESULTS.md").read_text() if (HERE / "RESULTS.md").exists() else ""
        (HERE / "RESULTS.md").write_text(keep_rest(text, old))
        print(f"wrote {HERE / 'results.json'} and {HERE / 'RESULTS.md'} "
              f"({results['total_s']:.0f} s)")
    if failed:
        print(f"CHECK FAILED: {failed}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
