"""The exported programs of the campaign kernels (``marv_jax.engine.cache``'s export layer):
a kernel stored by one run is loaded by the next without a trace, runs bitwise like
the traced kernel, and is never used once the package source or JAX differs.

In process, on a tiny campaign (one kernel of batch 8 on one device), with a cache folder of
the test's own; the cache's state of this process is put back afterwards.
"""

from __future__ import annotations

import gc
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marv_jax.engine import cache, campaign, kernel
from marv_jax.engine.problem import Problem
from marv_jax.model import tlc
from marv_jax.model.columns import METRIC_COLUMNS
from marv_jax.scenario import config

_EXACT = 0.0  # the same program on the same inputs: bitwise (largest |a − b| allowed)

TINY = {
    "name": "tiny_export",
    "seed": 5,
    "samples": 8,
    "chunk_size": 8,
    "initial": {"alt_m": 25000.0},
    "command": {"profile": "step", "final_deg": 3.0},
    "sim": {"duration_s": 0.05, "dt_s": 0.001, "save_every": 10},
    "dispersions": [
        {"path": "aero.cy_alpha", "dist": "relative", "pct": 30},
        {"path": "wind.azimuth_deg", "dist": "uniform", "low": 0.0, "high": 360.0},
    ],
}


def _plant():
    return Problem(config.campaign_from_dict(TINY))


def _outputs(kern, plant):
    ids = np.arange(kern.batch)
    values = plant.sampler.values(ids)
    return jax.device_get(kern.compiled(kern.put(plant, plant.leaves(values, ids))))


def _kernel(plant):
    kernel._KERNELS.clear()  # the process cache would hide the export layer
    return kernel.get_kernel(plant, kernel.LANES, kernel.select_devices(1))


def _max_diff(a, b) -> float:
    diffs = jax.tree_util.tree_map(
        lambda x, y: 0.0 if np.array_equal(x, y, equal_nan=True) else float("inf"), a, b)
    return max(jax.tree_util.tree_leaves(diffs))


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """In a fresh cache folder, the tiny kernel traced as without the export layer (the
    reference), then exported and stored (a miss), then loaded (a hit); the process's cache
    state restored after. Two compiles of the model (the traced and the exported program) are
    this file's time."""
    state = dict(cache._STATE)
    previous = jax.config.jax_compilation_cache_dir
    folder = tmp_path_factory.mktemp("export") / "cache"
    plant = _plant()
    try:
        cache.configure(True, folder)
        with pytest.MonkeyPatch.context() as m:
            m.setattr(cache, "export_available", lambda: "switched off by the test")
            traced = _kernel(plant)
        out = {"plant": plant, "dir": folder, "traced": traced,
               "ref": _outputs(traced, plant)}
        before = dict(kernel.TRACE_COUNT), dict(kernel.LOAD_COUNT)
        out["stored"] = _kernel(plant)
        out["loaded"] = _kernel(plant)
        out["traces"] = kernel.TRACE_COUNT["sweep"] - before[0]["sweep"]
        out["loads"] = kernel.LOAD_COUNT["sweep"] - before[1]["sweep"]
        yield out
    finally:
        kernel._KERNELS.clear()
        cache._STATE.update(state)
        jax.config.update("jax_compilation_cache_dir", previous)
        cache._reset()


@pytest.mark.slow
def test_an_exported_kernel_round_trips_bitwise(runs):
    """Traced (cache off), exported and stored (a miss), loaded (a hit: no trace): the same
    metrics and statuses, bitwise."""
    plant = runs["plant"]
    assert runs["traced"].export == "fallback: switched off by the test"
    assert runs["stored"].export == "miss"
    assert (runs["loaded"].export, runs["loaded"].cache) == ("hit", "hit")
    assert (runs["traces"], runs["loads"]) == (1, 1)  # the miss traced, the hit did not
    assert len(list((runs["dir"] / cache.EXPORT_DIR).glob("*.bin"))) == 1
    assert _max_diff(runs["ref"], _outputs(runs["stored"], plant)) <= _EXACT
    assert _max_diff(runs["ref"], _outputs(runs["loaded"], plant)) <= _EXACT


@pytest.mark.slow
def test_a_stale_entry_is_never_loaded(runs, monkeypatch):
    """An edited package (another source hash), another JAX, or an entry whose recorded key
    is not the one asked for: a miss, the kernel traced again."""
    plant = runs["plant"]
    monkeypatch.setitem(cache._STATE, "dir", runs["dir"])  # the folder of the stored entry
    devs = kernel.select_devices(1)
    key = kernel.export_key(plant, kernel.LANES, devs)
    assert cache.load_export(key) is not None and kernel.export_ready(plant, kernel.LANES,
                                                                        devs)
    with monkeypatch.context() as m:
        m.setattr(cache, "source_hash", lambda: "0" * 64)  # as if a model file had been edited
        assert kernel.export_key(plant, kernel.LANES, devs) != key
        assert not kernel.export_ready(plant, kernel.LANES, devs)
        traces = kernel.TRACE_COUNT["sweep"]
        assert _kernel(plant).export == "miss"
        assert kernel.TRACE_COUNT["sweep"] == traces + 1
    with monkeypatch.context() as m:
        m.setattr(jax, "__version__", "0.0.0")
        other = kernel.export_key(plant, kernel.LANES, devs)
        assert other != key and cache.load_export(other) is None
    # A file renamed to another key's name (or a hash collision) is refused by its own key text.
    forged = cache._export_path(key + "x")
    forged.write_bytes(cache._export_path(key).read_bytes())
    assert cache.load_export(key + "x") is None
    # The key covers the batch and the kind of kernel.
    assert kernel.export_key(plant, 2 * kernel.LANES, devs) != key
    assert kernel.export_key(plant, kernel.LANES, devs, save_every=10) != key


@pytest.mark.slow
def test_a_law_patched_from_outside_the_package_is_another_program(runs, tmp_path,
                                                                   monkeypatch):
    """A law edited between two runs (here monkeypatched, as a notebook or a
    plug-in would, to command zero) is traced anew — neither the process's kernel nor the
    exported program of the stock law is reused — so the rows and the saved histories change;
    the stock law back, its stored program is loaded again and gives the stock rows bitwise."""
    import pandas as pd

    monkeypatch.setitem(cache._STATE, "dir", runs["dir"])
    c = config.campaign_from_dict({**TINY, "outputs": {"histories": {
        "first": 2, "worst": 0, "metric": "overshoot_pct", "save_every": 10}}})

    def run(name):
        res = campaign.run_campaign(c, tmp_path / name, quiet=True)
        assert res.complete and res.histories_written
        return (pd.read_parquet(tmp_path / name / "runs").sort_values("sample_id"),
                pd.read_parquet(tmp_path / name / "histories.parquet"),
                campaign.io.read_json(tmp_path / name / "manifest.json")["timings"]["cache"])

    kernel._KERNELS.clear()
    stock_rows, stock_hist, _ = run("stock")
    with monkeypatch.context() as m:
        m.setattr(tlc, "tlc_command_m",
                  lambda ctrl, cpl, g_f, ref, gamma, *a, **k: jnp.zeros_like(gamma))
        zero_rows, zero_hist, zero_cache = run("zero")  # the process's kernels not cleared
    assert zero_cache["export"] == {"sweep": "miss", "history": "miss"}  # traced anew
    moved = [m for m in METRIC_COLUMNS if not np.array_equal(
        zero_rows[m].to_numpy(), stock_rows[m].to_numpy(), equal_nan=True)]
    assert "peak_mass_offset_m" in moved, moved  # no command: the masses stay put
    assert not zero_hist.equals(stock_hist)
    kernel._KERNELS.clear()
    again_rows, again_hist, again_cache = run("again")
    assert again_cache["export"] == {"sweep": "hit", "history": "hit"}
    assert again_rows.equals(stock_rows) and again_hist.equals(stock_hist)


def test_the_code_hash_sees_a_patched_function_and_a_patched_constant(monkeypatch):
    """cache.code_hash follows names: a function named by a function it reaches, an attribute
    of a module it names, a module constant (its bytes); deterministic, and cheap (< 0.5 s
    bound: ≈ 20 ms measured on 2 cores)."""
    import time

    t0 = time.perf_counter()
    h = kernel.traced_code_hash()
    assert time.perf_counter() - t0 < 0.5
    assert kernel.traced_code_hash() == h
    with monkeypatch.context() as m:
        m.setattr(tlc, "safe_gain", lambda g_f: g_f)  # named inside tlc.tlc_command_m
        assert kernel.traced_code_hash() != h
    from marv_jax.model import atmosphere

    tables = [k for k, v in vars(atmosphere).items() if isinstance(v, np.ndarray)]
    if tables:
        with monkeypatch.context() as m:
            m.setattr(atmosphere, tables[0], getattr(atmosphere, tables[0]) * 1.01)
            assert kernel.traced_code_hash() != h
    assert kernel.traced_code_hash() == h


@pytest.mark.slow
def test_a_kernel_that_cannot_be_exported_is_traced(runs, monkeypatch):
    """jax.export refusing a program: the kernel is traced as before (here a hit in JAX's cache:
    the reference's executable) and the manifest's field says why."""
    def refuse(*_args, **_kwargs):
        raise RuntimeError("this program cannot be exported")

    monkeypatch.setattr(cache, "source_hash", lambda: "1" * 64)  # no stored entry to load
    monkeypatch.setattr(jax.export, "export", refuse)
    kern = _kernel(runs["plant"])
    assert kern.export == "fallback: RuntimeError: this program cannot be exported"
    assert kern.cache == "hit"
    assert _max_diff(runs["ref"], _outputs(kern, runs["plant"])) <= _EXACT


def test_the_source_hash_sees_an_edit_anywhere(tmp_path):
    """A changed byte, a new module or a renamed one in any subfolder changes the hash."""
    (tmp_path / "model").mkdir()
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "model" / "b.py").write_text("y = 2\n")
    (tmp_path / "notes.txt").write_text("not source\n")
    h0 = cache.tree_hash(tmp_path)
    (tmp_path / "notes.txt").write_text("still not source\n")
    assert cache.tree_hash(tmp_path) == h0
    (tmp_path / "model" / "b.py").write_text("y = 3\n")
    h1 = cache.tree_hash(tmp_path)
    assert h1 != h0
    (tmp_path / "model" / "c.py").write_text("")
    h2 = cache.tree_hash(tmp_path)
    assert h2 != h1
    (tmp_path / "model" / "c.py").rename(tmp_path / "model" / "d.py")
    assert cache.tree_hash(tmp_path) not in (h0, h1, h2)
    import marv_jax

    assert cache.source_hash() == cache.tree_hash(Path(marv_jax.__file__).resolve().parent)


# --- the bound on the cache's size (MARV_CACHE_MAX_MB) -------------------------------------------

def test_evict_exports_deletes_the_least_recently_used_until_under_the_bound(tmp_path):
    """Four 1000-byte entries used at t = 1, 2, 3, 4 under a bound of 2500 bytes: the two oldest
    go; the entry just written is kept even when it is the oldest; no bound deletes nothing."""
    import os

    paths = []
    for i, name in enumerate(["a", "b", "c", "d"]):
        path = tmp_path / f"{name}.bin"
        path.write_bytes(b"x" * 1000)
        os.utime(path, (i + 1.0, i + 1.0))
        paths.append(path)
    (tmp_path / "other.txt").write_bytes(b"y" * 10_000)  # not an entry: never counted
    assert cache.evict_exports(tmp_path, -1) == []
    gone = cache.evict_exports(tmp_path, 2500, keep=paths[0])
    assert gone == [paths[1], paths[2]]
    assert [p.exists() for p in paths] == [True, False, False, True]
    assert (tmp_path / "other.txt").exists()


def test_max_bytes_reads_marv_cache_max_mb(monkeypatch):
    monkeypatch.delenv("MARV_CACHE_MAX_MB", raising=False)
    assert cache.max_bytes() == cache.DEFAULT_MAX_MB * 2**20
    monkeypatch.setenv("MARV_CACHE_MAX_MB", "1.5")
    assert cache.max_bytes() == int(1.5 * 2**20)
    monkeypatch.setenv("MARV_CACHE_MAX_MB", "-1")
    assert cache.max_bytes() == -1
    monkeypatch.setenv("MARV_CACHE_MAX_MB", "lots")  # a typo is the default, not an error
    assert cache.max_bytes() == cache.DEFAULT_MAX_MB * 2**20


@pytest.mark.slow
def test_a_loaded_entry_counts_as_used(runs):
    """Loading an exported program touches it, so the eviction keeps the programs in use."""
    import os

    entries = sorted((runs["dir"] / cache.EXPORT_DIR).glob("*.bin"))
    assert entries
    for path in entries:
        os.utime(path, (1.0, 1.0))
    _kernel(runs["plant"])  # loads the sweep's entry
    assert max(p.stat().st_mtime for p in entries) > 1.0


def test_configure_bounds_jax_cache(tmp_path, monkeypatch):
    """JAX's own executables get the same bound (its LRU eviction,
    ``jax_compilation_cache_max_size``)."""
    state = dict(cache._STATE)
    previous = jax.config.jax_compilation_cache_dir
    previous_max = jax.config.jax_compilation_cache_max_size
    monkeypatch.setenv("MARV_CACHE_MAX_MB", "64")
    try:
        cache.configure(True, tmp_path / "c")
        assert jax.config.jax_compilation_cache_max_size == 64 * 2**20
    finally:
        jax.config.update("jax_compilation_cache_max_size", previous_max)
        cache._STATE.update(state)
        jax.config.update("jax_compilation_cache_dir", previous)
        cache._reset()


def _memory_maps() -> int:
    return sum(1 for _ in open(f"/proc/{os.getpid()}/maps"))


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="Linux's /proc counts the maps")
def test_a_process_keeps_its_recent_kernels_and_frees_the_others(runs, monkeypatch):
    """get_kernel keeps the most recently used kernels only (cache.Recent, KERNELS_MAX); a
    dropped kernel frees its executable's memory maps. Each compiled program holds ≈ 1 000 of
    the 65 530 Linux allows a process: the full suite, keeping every kernel it compiled, ran
    out of them and crashed (a segmentation fault loading its next program)."""
    monkeypatch.setattr(kernel, "_KERNELS", cache.Recent(1))
    plant, devices = runs["plant"], kernel.select_devices(1)
    first = kernel.get_kernel(plant, kernel.LANES, devices)
    assert kernel.get_kernel(plant, kernel.LANES, devices).cache == "process"  # kept
    before = _memory_maps()
    second = kernel.get_kernel(plant, 2 * kernel.LANES, devices)  # drops the first
    grown = _memory_maps()
    assert list(kernel._KERNELS.values())[0].compiled is second.compiled
    assert kernel.get_kernel(plant, kernel.LANES, devices).cache != "process"  # compiled again
    del first
    gc.collect()
    kernel._KERNELS.clear()
    gc.collect()
    assert grown - before > 100  # a kernel's executable: its own maps (≈ 1 000 measured)
    assert _memory_maps() < grown - (grown - before) // 2, (before, grown, _memory_maps())
