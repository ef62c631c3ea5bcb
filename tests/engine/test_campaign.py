"""Dispersion campaigns: the batched runner, resume, shards, bad input (the sampler:
tests/engine/test_sampling.py).

Kept fast on 2 CPU cores: one tiny campaign (0.3 s of flight, a few dozen samples) whose
compiled kernels are shared by every test (the runner caches them per process; subprocesses
reuse them through a JAX persistent compilation cache in a temporary folder).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from support import TINY, assert_rows_equal, marv, read_rows, tiny, write_yaml

from marv_jax import cli
from marv_jax.engine import campaign, kernel, sampling
from marv_jax.engine.problem import Problem
from marv_jax.model.columns import AIR_COLUMNS, LABEL_COLUMNS, METRIC_COLUMNS
from marv_jax.numerics.integrate import history_times
from marv_jax.scenario import config
from marv_jax.store import io, layout, results

REPO = Path(__file__).resolve().parents[2]

@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A temporary folder and a JAX persistent compilation cache shared with subprocesses."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache as cc

    root = tmp_path_factory.mktemp("campaign")
    cache = root / "jax_cache"
    previous = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", str(cache))
    cc.reset_cache()
    env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(cache))
    env.pop("XLA_FLAGS", None)
    yield {"root": root, "env": env}
    jax.config.update("jax_compilation_cache_dir", previous)
    cc.reset_cache()


@pytest.fixture(scope="module")
def ref(work):
    """The reference run (chunk size 8: three part files), traced and compiled from scratch."""
    yaml_path = write_yaml(work["root"] / "tiny.yaml", TINY)
    c = config.load_campaign(yaml_path)
    kernel._KERNELS.clear()
    before = dict(kernel.TRACE_COUNT), dict(kernel.LOAD_COUNT)
    out = work["root"] / "ref"
    result = campaign.run_campaign(c, out, quiet=True)
    # A kernel is traced, or loaded as an exported program stored by an earlier session.
    traces = {k: kernel.TRACE_COUNT[k] - before[0][k] + kernel.LOAD_COUNT[k] - before[1][k]
              for k in before[0]}
    return {"yaml": yaml_path, "campaign": c, "out": out, "result": result,
            "rows": read_rows(out), "traces": traces}


# --- the schema and the sampler ------------------------------------------------------------------

def test_campaign_schema_reuses_the_scenario():
    assert issubclass(config.Campaign, config.Scenario)
    c = config.campaign_from_dict(tiny())
    assert c.sampler == "mc" and c.precision == "float64" and c.bounds is None
    p = config.to_params(c)  # a campaign is a scenario
    assert float(p.initial.alt_m) == 25000.0


def test_config_hash_covers_results_not_operations():
    h = layout.config_hash(config.campaign_from_dict(tiny()))
    same = [tiny(name="renamed"), tiny(description="x"), tiny(bounds=[{"metric": "a"}]),
            tiny(outputs={"histories": {"first": 0, "worst": 9}}),
            tiny(chunk_size=8), tiny(sim=dict(TINY["sim"], save_every=10)),
            tiny(samples=25)]  # mc: sample i depends on (seed, i), so a campaign can grow
    for d in same:
        assert layout.config_hash(config.campaign_from_dict(d)) == h
    lhs = layout.config_hash(config.campaign_from_dict(tiny(sampler="lhs")))
    assert layout.config_hash(config.campaign_from_dict(tiny(sampler="lhs", samples=25))) != lhs
    changed = [tiny(seed=12), tiny(chunk_size=7), tiny(sampler="lhs"),
               tiny(precision="float32"), tiny(initial={"alt_m": 25001.0})]
    for d in changed:
        assert layout.config_hash(config.campaign_from_dict(d)) != h
    # chunk_size is capped at samples: the same partition, the same hash
    assert (layout.config_hash(config.campaign_from_dict(tiny(chunk_size=24)))
            == layout.config_hash(config.campaign_from_dict(tiny(chunk_size=1000))))


# --- the runner ----------------------------------------------------------------------------------

@pytest.mark.slow
def test_reference_run_files_and_compile_once(ref):
    out, rows, res = ref["out"], ref["rows"], ref["result"]
    assert res.complete and not res.interrupted and res.chunks_done == [0, 1, 2]
    assert ref["traces"] == {"sweep": 1, "history": 1}  # 3 chunks, one trace (or load) each
    assert sorted(p.name for p in (out / "runs").iterdir()) == [
        "part-00000.parquet", "part-00001.parquet", "part-00002.parquet"]
    inputs = ["aero.cy_alpha", "aero.mz0", "aero.mz_alpha", "atmosphere.density_factor",
              "wind.scale", "wind.azimuth_deg", "vehicle.inertia_x_kgm2", "group.moments"]
    assert list(rows.columns) == ["sample_id", "status", *inputs, *METRIC_COLUMNS, *AIR_COLUMNS,
                                  *LABEL_COLUMNS]
    assert rows["sample_id"].tolist() == list(range(24))
    assert rows["sample_id"].dtype == np.int64
    assert rows["wind.azimuth_deg"].max() > 90  # YAML units (degrees)
    assert rows["max_q_pa"].std() > 0
    h = layout.config_hash(ref["campaign"])
    for p in (out / "runs").iterdir():
        assert io.parquet_metadata(p)["config_hash"] == h
    m = io.read_json(out / "manifest.json")
    assert m["config_hash"] == h and m["status"] == "complete" and m["chunks_done"] == [0, 1, 2]
    assert m["campaign"]["dispersions"][1]["paths"] == ["aero.mz0", "aero.mz_alpha"]
    assert m["dispersed"] == ["aero.cy_alpha", "group.moments", "atmosphere.density_factor",
                              "wind.scale", "wind.azimuth_deg", "vehicle.inertia_x_kgm2",
                              *AIR_COLUMNS]  # a windy campaign: the air summaries are inputs
    assert {"jax", "jaxlib", "marv_jax"} <= set(m["package"]) and m["devices"]["count"] == 1
    assert m["timings"]["samples_run"] == 24 and m["timings"]["samples_per_s"] > 0
    # histories: first 2 and worst 2, long format, every saved time of a run
    hist = pd.read_parquet(out / "histories.parquet")
    assert set(rows["status"].astype(str)) == {"ok"} and rows["overshoot_pct"].std() > 0
    t = history_times(500, 0.001, 50)
    first = hist[hist["selection"] == "first"]
    assert sorted(set(first["sample_id"])) == [0, 1] and len(first) == 2 * len(t)
    worst = hist[hist["selection"] == "worst"]
    expect = rows.sort_values(["overshoot_pct", "sample_id"], ascending=[False, True])
    assert list(dict.fromkeys(worst["sample_id"])) == expect["sample_id"].tolist()[:2]
    assert list(hist.columns[:3]) == ["sample_id", "selection", "t_s"]
    # running it again finds everything done: nothing traced, nothing re-run
    before = dict(kernel.TRACE_COUNT)
    again = campaign.run_campaign(ref["campaign"], out, quiet=True)
    assert again.chunks_run == 0 and again.complete and kernel.TRACE_COUNT == before


@pytest.mark.slow
def test_bitwise_equal_for_chunk_sizes_1_7_64(ref, work):
    c = ref["campaign"]
    for size in (1, 64):
        assert_rows_equal(kernel.compute_rows(c, np.arange(24), chunk_size=size), ref["rows"])
    out = work["root"] / "chunk7"
    before = kernel.TRACE_COUNT["sweep"]
    assert cli.main(["run", str(ref["yaml"]), "--out", str(out), "--chunk-size", "7",
                     "--quiet"]) == 0
    assert kernel.TRACE_COUNT["sweep"] == before  # chunk 7 runs in the kernel of batch 8
    assert len(io.list_parts(out / "runs")) == 4
    assert_rows_equal(read_rows(out), ref["rows"])


@pytest.mark.slow
def test_bitwise_equal_on_two_devices(ref, work):
    out = work["root"] / "two_devices"
    env = dict(work["env"], XLA_FLAGS="--xla_force_host_platform_device_count=2")
    r = marv("run", str(ref["yaml"]), "--out", str(out), "--chunk-size", "7", "--devices", "2",
             "--oversubscribe",  # bitwise across device counts, whatever this machine's cores
             "--quiet", "--set", "outputs.histories.first=0", "--set",
             "outputs.histories.worst=0", env=env)
    assert r.returncode == 0, r.stderr
    m = io.read_json(out / "manifest.json")
    assert m["devices"]["count"] == 2 and m["kernel"]["batch"] == 16
    assert_rows_equal(read_rows(out), ref["rows"])


def test_sample_rerun_equals_its_row(ref, work, capsys):
    out = work["root"] / "sample5"
    assert cli.main(["simulate", str(ref["yaml"]), "--sample", "5", "--out", str(out)]) == 0
    got = json.loads((out / "metrics.json").read_text())
    row = ref["rows"].iloc[5]
    assert got["sample_id"] == 5 and got["status"] == row["status"]
    for m in METRIC_COLUMNS:
        want = float(row[m])
        assert (got[m] is None and math.isnan(want)) or got[m] == want, m
    for col in ("aero.cy_alpha", "wind.azimuth_deg", "group.moments"):
        assert got[col] == float(row[col])
    traj = pd.read_parquet(out / "trajectory.parquet")
    assert len(traj) == len(history_times(500, 0.001, 50))
    assert (out / "trajectory.png").exists()
    # a campaign file without --sample is refused with a hint
    assert cli.main(["simulate", str(ref["yaml"]), "--out", str(work["root"] / "x")]) == 2
    assert "--sample" in capsys.readouterr().err
    assert cli.main(["simulate", str(ref["yaml"]), "--sample", "24", "--out",
                     str(work["root"] / "x")]) == 2
    assert not (work["root"] / "x").exists()


def test_diverging_sample_is_a_row_and_spares_its_chunk(ref, work):
    d = tiny()
    d["dispersions"][-1] = {"path": "vehicle.inertia_x_kgm2", "dist": "choice",
                            "values": [150.0, 150.0, 150.0, 1e-6]}
    c = config.campaign_from_dict(d)
    rows = campaign.run_campaign(c, work["root"] / "diverging", quiet=True)
    assert rows.complete
    df = read_rows(work["root"] / "diverging")
    bad = df["vehicle.inertia_x_kgm2"] == 1e-6
    assert bad.any() and (~bad).any()
    assert set(df.loc[bad, "status"].astype(str)) <= {"nonfinite", "below_ground",
                                                       "singular_attitude"}
    assert (df.loc[~bad, "status"].astype(str) == ref["rows"].loc[~bad, "status"]).all()
    chunks_with_both = {i // 8 for i in df.index[bad]} & {i // 8 for i in df.index[~bad]}
    assert chunks_with_both
    assert_rows_equal(df[~bad], ref["rows"][~bad])


@pytest.mark.slow
def test_sigkill_then_resume_gives_the_uninterrupted_rows(ref, work):
    c = config.load_campaign(ref["yaml"], ["samples=400"])
    expect = kernel.compute_rows(c, np.arange(400), chunk_size=64)
    out = work["root"] / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "marv_jax.cli", "run", str(ref["yaml"]),
                             "--samples", "400", "--out", str(out), "--quiet"], cwd=REPO,
                            env=work["env"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 240
    while not io.list_parts(out / "runs") and proc.poll() is None and time.time() < deadline:
        time.sleep(0.005)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    n_before = len(io.list_parts(out / "runs"))
    assert 0 < n_before < 50, n_before
    result = campaign.run_campaign(c, out, quiet=True, histories=False)
    assert result.complete and result.chunks_run == 50 - n_before
    assert_rows_equal(read_rows(out), expect)
    assert not [p for p in (out / "runs").iterdir() if p.name.startswith(".")]
    assert cli.main(["verify", str(out)]) == 0


def test_ctrl_c_stops_after_the_chunk_in_flight(ref, work, capsys):
    out = work["root"] / "ctrl_c"
    args = ["run", str(ref["yaml"]), "--samples", "120", "--out", str(out), "--quiet"]

    def interrupt():
        deadline = time.time() + 120
        while not io.list_parts(out / "runs"):
            time.sleep(0.002)
            if time.time() > deadline:
                return
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=interrupt, daemon=True).start()
    assert cli.main(args) == 130
    done = io.list_parts(out / "runs")
    assert 0 < len(done) < 15
    assert io.read_json(out / "manifest.json")["status"] == "interrupted"
    assert cli.main(args) == 0
    c = config.load_campaign(ref["yaml"], ["samples=120"])
    assert_rows_equal(read_rows(out).iloc[:24], ref["rows"])
    assert len(read_rows(out)) == 120 and io.read_json(out / "manifest.json")["complete"]
    assert layout.config_hash(c) == io.read_json(out / "manifest.json")["config_hash"]
    capsys.readouterr()


def test_shards_merge_and_verify(ref, work, capsys):
    root = work["root"]
    for k in (0, 1):
        assert cli.main(["run", str(ref["yaml"]), "--shard", f"{k}/2", "--out",
                         str(root / f"shard{k}"), "--quiet"]) == 0
    assert sorted(io.list_parts(root / "shard0" / "runs")) == [0, 2]
    assert sorted(io.list_parts(root / "shard1" / "runs")) == [1]
    assert not (root / "shard0" / "histories.parquet").exists()
    capsys.readouterr()
    assert cli.main(["verify", str(root / "shard0")]) == 1
    assert "8-15" in capsys.readouterr().err
    merged = root / "merged"
    assert cli.main(["merge", str(root / "shard0"), str(root / "shard1"), "--out",
                     str(merged)]) == 0
    assert_rows_equal(read_rows(merged), ref["rows"])
    m = io.read_json(merged / "manifest.json")
    assert m["complete"] and m["config_hash"] == layout.config_hash(ref["campaign"])
    capsys.readouterr()
    assert cli.main(["verify", str(merged)]) == 0
    assert capsys.readouterr().out.startswith("ok: 24 samples")
    (merged / "runs" / "part-00001.parquet").unlink()
    assert cli.main(["verify", str(merged)]) == 1
    err = capsys.readouterr().err
    assert "missing" in err and "8-15" in err
    # shards of different campaigns are not merged
    other = root / "other"
    assert cli.main(["run", str(ref["yaml"]), "--set", "seed=5", "--shard", "0/2", "--out",
                     str(other), "--quiet"]) == 0
    assert cli.main(["merge", str(root / "shard1"), str(other), "--out",
                     str(root / "bad_merge")]) == 2
    assert "different campaigns" in capsys.readouterr().err
    assert not (root / "bad_merge").exists()


def test_another_campaign_in_the_folder_is_refused_unless_force(ref, work, capsys):
    out = work["root"] / "refuse"
    assert cli.main(["run", str(ref["yaml"]), "--out", str(out), "--quiet"]) == 0
    before = {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()}
    capsys.readouterr()
    assert cli.main(["run", str(ref["yaml"]), "--set", "seed=12", "--out", str(out),
                     "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(out) in err and "another campaign" in err and "--force" in err
    assert {p.name: p.stat().st_mtime_ns for p in (out / "runs").iterdir()} == before
    assert cli.main(["run", str(ref["yaml"]), "--set", "seed=12", "--out", str(out), "--quiet",
                     "--force"]) == 0
    m = io.read_json(out / "manifest.json")
    assert m["seed"] == 12 and m["complete"]


# --- bad input: exit 2, a message naming file, key and line, nothing created ---------------------

BAD = {
    "unknown key": ("sampels: 10\n", "sampels", "Extra inputs are not permitted"),
    "unknown key in a dispersion": (
        "dispersions:\n  - {path: aero.cx0, dist: uniform, low: 0, high: 1, std: 3}\n",
        "dispersions.0.std", "Extra inputs"),
    "wrong type": ("samples: many\n", "samples", "valid integer"),
    "unknown parameter path": (
        "dispersions:\n  - {path: aero.cy_alfa, dist: relative, pct: 30}\n",
        "dispersions.0.path", "unknown parameter path 'aero.cy_alfa'"),
    "unknown distribution": (
        "dispersions:\n  - path: aero.cx0\n    dist: gauss\n", "dispersions.0.dist",
        "unknown distribution 'gauss'"),
    "low > high": (
        "dispersions:\n  - {path: wind.scale, dist: uniform, low: 1, high: 0.5}\n",
        "dispersions.0.high", "low (1) > high (0.5)"),
    "std < 0": (
        "dispersions:\n  - {path: aero.cx0, dist: normal, mean: 0.08, std: -0.01}\n",
        "dispersions.0.std", "greater than or equal to 0"),
    "samples <= 0": ("samples: 0\n", "samples", "greater than 0"),
    "relative pct >= 100 flips a coefficient's sign": (
        "dispersions:\n  - {path: aero.mz0, dist: relative, pct: 150}\n",
        "dispersions.0.pct", "reverses the sign of 'aero.mz0' (nominal 0.006807) in 16.7 %"),
    "relative crossing zero of a positive parameter": (
        "dispersions:\n  - {path: vehicle.mass_kg, dist: relative, pct: 120}\n",
        "dispersions.0.pct", "crosses zero for 'vehicle.mass_kg'"),
    # the loop closure and the hand-over state (docs/model.md §3e, §7c)
    "unknown loop closure": ("controller: {loop_closure: smooth}\n", "controller.loop_closure",
                             "'bumpless' or 'zero_rate'"),
    "unknown capture": ("controller: {capture: gentle}\n", "controller.capture",
                        "'authority' or 'none'"),
    "capture bandwidth <= 0": ("controller: {capture_omega_max: 0.0}\n",
                               "controller.capture_omega_max", "greater than 0"),
    "capture authority <= 0": ("controller: {capture_authority: -0.1}\n",
                               "controller.capture_authority", "greater than 0"),
    "a dispersed capture bandwidth crossing 0": (
        "dispersions:\n  - {path: controller.capture_omega_max, dist: uniform, low: -1, high: 5}\n",
        "dispersions.0.low", "must stay > 0"),
    "unknown hand-over": ("initial: {handover: tumbling}\n", "initial.handover",
                          "'body_rates' or 'coning'"),
    "a coning key with body rates": ("initial: {beta_offset_deg: 0.2}\n",
                                     "initial.beta_offset_deg", "initial.handover: coning"),
    "a body rate with coning": ("initial: {handover: coning, wy_dps: 0.5}\n", "initial.wy_dps",
                                "initial.handover: body_rates"),
}


def _bad_yaml(tmp: Path, snippet: str) -> tuple[Path, int]:
    """The tiny campaign with ``snippet``'s top-level keys replaced; the snippet's line."""
    base = {k: v for k, v in TINY.items() if k not in yaml.safe_load(snippet)}
    head = yaml.safe_dump(base, sort_keys=False)
    path = tmp / "bad.yaml"
    path.write_text(head + snippet)
    return path, head.count("\n") + 1


@pytest.mark.parametrize("case", list(BAD))
def test_bad_input_exit_2_names_file_key_line(case, tmp_path, capsys):
    snippet, key, msg = BAD[case]
    path, first_line = _bad_yaml(tmp_path, snippet)
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and f"key '{key}'" in err and msg in err, err
    lines = [int(x) for x in __import__("re").findall(r"\(line (\d+)\)", err)]
    assert lines and first_line <= lines[0] <= first_line + snippet.count("\n"), err
    assert not out.exists()


def test_relative_sign_change_runs_when_the_yaml_says_so():
    """pct ≥ 100 on a coefficient is refused unless ``allow_sign_change: true``; then the draws
    really cross zero, in the stated fraction (uniform: (1 − 100/pct)/2 = 1/6 at 150 %)."""
    c = config.campaign_from_dict(tiny(samples=600, dispersions=[
        {"path": "aero.mz0", "dist": "relative", "pct": 150, "allow_sign_change": True}]))
    values = sampling.Sampler(c).values(np.arange(600))["aero.mz0"]
    assert abs(np.mean(values < 0) - 1 / 6) < 4 * np.sqrt((1 / 6) * (5 / 6) / 600)


def test_an_mc_campaign_grows_in_place_and_an_lhs_one_says_why_not(ref, work, capsys):
    """16 → 24 samples into one folder: only the new chunk runs and the rows are the 24-sample
    run's, bitwise; an lhs design of another size is refused with the reason."""
    c16 = config.campaign_from_dict(tiny(samples=16))
    out = work["root"] / "grow"
    first = campaign.run_campaign(c16, out, quiet=True, histories=False)
    assert first.chunks_run == 2
    grown = campaign.run_campaign(ref["campaign"], out, quiet=True, histories=False)
    assert grown.chunks_run == 1 and grown.complete
    assert_rows_equal(read_rows(out), ref["rows"])
    lhs = work["root"] / "lhs"
    campaign.run_campaign(config.campaign_from_dict(tiny(sampler="lhs", samples=16)), lhs,
                          quiet=True, histories=False)
    with pytest.raises(config.ConfigError, match="a lhs design depends on the number of samples"):
        campaign.run_campaign(config.campaign_from_dict(tiny(sampler="lhs")), lhs, quiet=True)


def test_progress_lines_when_stderr_is_not_a_terminal(monkeypatch, capsys):
    """CI, nohup and pipes get timed progress lines (samples/s and ETA), quiet gets none."""
    monkeypatch.setattr(campaign, "PROGRESS_EVERY_S", 0.0)
    bar = campaign._progress(10, False, "camp")  # capsys's stderr is no terminal
    bar.update(4)
    bar.update(6)
    bar.close()
    err = capsys.readouterr().err
    assert "camp: 4/10 samples" in err and "samples/s, ETA" in err
    assert "camp: 10/10 samples" in err and "done in" in err
    quiet = campaign._progress(10, True, "camp")
    quiet.update(10)
    quiet.close()
    assert capsys.readouterr().err == ""


def test_duplicate_yaml_key_exit_2_names_key_and_both_lines(tmp_path, capsys):
    """PyYAML keeps the last of two equal keys silently; a campaign file must not."""
    snippet = "sim:\n  duration_s: 0.5\n  dt_s: 0.001\n  dt_s: 0.002\n"
    path, first = _bad_yaml(tmp_path, snippet)
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "key 'dt_s' appears twice" in err, err
    assert f"(lines {first + 2} and {first + 3})" in err, err
    assert not (tmp_path / "out").exists()


def test_more_devices_than_cores_is_refused_unless_asked(ref, tmp_path, capsys):
    cores = cli._cores()
    out = tmp_path / "out"
    assert cli.main(["run", str(ref["yaml"]), "--out", str(out), "--devices",
                     str(cores + 97), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"--devices {cores + 97}" in err and "--oversubscribe" in err
    assert not out.exists()


def test_verify_of_a_folder_that_is_no_campaign_exits_2(tmp_path, capsys):
    (tmp_path / "stuff").mkdir()
    assert cli.main(["verify", str(tmp_path / "stuff")]) == 2
    assert "not a campaign output folder" in capsys.readouterr().err
    assert cli.main(["verify", str(tmp_path / "missing")]) == 2


def test_output_files_honour_the_umask(ref):
    """Parts, manifest and histories get 0o666 & ~umask, as open() would (mkstemp's 0o600
    made them unreadable to the rest of a group)."""
    import stat

    umask = os.umask(0)
    os.umask(umask)
    want = 0o666 & ~umask
    out = ref["out"]
    files = [out / "manifest.json", out / "histories.parquet",
             *sorted((out / "runs").glob("part-*.parquet"))]
    for f in files:
        assert stat.S_IMODE(f.stat().st_mode) == want, (f, oct(f.stat().st_mode), oct(want))


def test_bad_flags_and_unwritable_output(ref, tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["run", str(ref["yaml"]), "--samples", "-5", "--out", str(out)]) == 2
    assert "key 'samples'" in capsys.readouterr().err
    assert cli.main(["run", str(ref["yaml"]), "--shard", "2/2", "--out", str(out)]) == 2
    assert "--shard" in capsys.readouterr().err
    assert cli.main(["run", str(tmp_path / "missing.yaml"), "--out", str(out)]) == 2
    assert "missing.yaml" in capsys.readouterr().err
    assert not out.exists()
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    assert cli.main(["run", str(ref["yaml"]), "--out", str(blocker / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "not writable" in err and "a_file" in err
    if os.geteuid() != 0:  # root writes anywhere
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        try:
            assert cli.main(["run", str(ref["yaml"]), "--out", str(locked / "out")]) == 2
            assert "not writable" in capsys.readouterr().err
            assert not (locked / "out").exists()
        finally:
            locked.chmod(0o700)


def test_shipped_campaigns_validate():
    names = {}
    for name in ("quickstart", "paper_dispersion", "paper_dispersion_grouped", "paper_continuous"):
        c = config.load_campaign(REPO / "campaigns" / f"{name}.yaml")
        names[name] = c
        assert c.name == name
    paper = names["paper_dispersion"]
    assert paper.samples == 10000
    aero = [d.path for d in paper.dispersions if d.path and d.path.startswith("aero.")]
    nonzero = [p for p in config.scalar_paths() if p.startswith("aero.")
               and not p.startswith(("aero.table_factors.", "aero.table_offsets."))
               and config.nominal_value(paper, p) != 0.0]  # the analytic constants
    assert sorted(aero) == sorted(nonzero)
    grouped = names["paper_dispersion_grouped"].dispersions[0]
    assert grouped.dist == "relative" and grouped.pct == 30 and sorted(grouped.paths) == sorted(
        nonzero)
    quick, twin = names["quickstart"], names["paper_continuous"]
    assert quick.samples == 64
    physics = ("initial", "controller", "command", "actuator", "sim", "aero", "vehicle",
               "atmosphere", "wind", "gust", "turbulence", "sensors")
    # the quickstart is the continuous twin's first 64 samples, and the twin is the main job
    # less its flight software (the INS, the computer) and their dispersions
    assert quick.dispersions == twin.dispersions
    for section in physics:
        assert getattr(quick, section) == getattr(twin, section), section
    flight_software = [d for d in paper.dispersions if d.path.startswith("sensors.")]
    assert [d for d in paper.dispersions if d not in flight_software] == twin.dispersions
    for section in ("initial", "command", "actuator", "aero", "vehicle", "atmosphere", "wind",
                    "gust", "turbulence"):
        assert getattr(twin, section) == getattr(paper, section), section


@pytest.mark.slow
def test_float32_precision_runs_close_to_float64(ref):
    c32 = config.campaign_from_dict(tiny(precision="float32"))
    rows = kernel.compute_rows(c32, np.arange(24))
    assert rows["status"].astype(str).tolist() == ref["rows"]["status"].astype(str).tolist()
    for col in ("aero.cy_alpha", "wind.azimuth_deg"):  # inputs are the same (float64) draws
        np.testing.assert_array_equal(rows[col], ref["rows"][col])
    for m in ("overshoot_pct", "settling_time_s", "max_q_pa", "peak_mass_offset_m"):
        np.testing.assert_allclose(rows[m], ref["rows"][m], rtol=1e-3, atol=1e-3)
    assert not np.array_equal(rows["max_q_pa"], ref["rows"]["max_q_pa"])  # really float32


_FLOWN = """
import sys
sys.path.insert(0, {root!r})
import numpy as np
from benchmarks import scenario
from marv_jax.engine import campaign, kernel
from marv_jax.engine import kernel
c = scenario.campaign_config(samples=16, chunk_size=16, extra={extra!r})
kernel.compute_rows(c, np.arange(16), devices=2, chunk_size=32).to_parquet({out!r})
"""

# Every random effect of the air on (docs/model.md §3a–3d): the start trimmed to it, layered wind
# and density drawn from the sample's key, a gust met in the window, and turbulence (10× the
# standard's severe level, so that it moves the metrics) from the counter-based noise stream.
REALISTIC = ("initial.trim_to=air", "wind.model=layered", "wind.direction_std_deg=30",
             "atmosphere.model=layered", "atmosphere.layered_std=0.02", "gust.shape=pulse",
             "gust.onset=time", "gust.onset_time_s=0.5", "gust.amplitude_mps=30",
             "gust.length_m=700", "turbulence.intensity=severe", "turbulence.scale=10",
             # entry body rates: the bumpless loop closure and its capture phase at work
             # (docs/model.md §7c; before the scan, on the closure grid: simulate.on_closure_grid)
             "initial.wx_dps=0.4", "initial.wy_dps=-0.3", "initial.wz_dps=0.2")


# the flight software of docs/model.md §7a on top: sensor bias, noise and lag (noise on the
# continuous law's grid), or all that read by a 500 Hz flight computer with a 4 ms delay (noise
# per frame; the delay line spans two frames). Before the first frame moved into the scan
# (simulate.pre_step) this case differed between 1 and 2 devices in the last bits.
SENSED = REALISTIC + ("sensors.roll.bias_deg=0.01", "sensors.roll.noise_deg=0.0005",
                      "sensors.rate_x.noise_dps=0.005", "sensors.rate_x.lag_s=0.004",
                      "sensors.velocity.noise_mps=0.5", "sensors.altitude.bias_m=50")
SAMPLED = SENSED + ("controller.rate_hz=500", "controller.delay_s=0.004")
# the strapdown INS of docs/model.md §7d read by the 500 Hz computer, a coning hand-over state
NAVIGATED = REALISTIC + ("sensors.model=ins", "sensors.ins.grade=tactical",
                         "sensors.ins.turn_on_bias_x_dph=5", "sensors.ins.alignment_y_deg=0.05",
                         "sensors.tick_s=0.002", "controller.rate_hz=500",
                         "controller.delay_s=0.002", "initial.handover=coning",
                         "initial.wy_dps=0", "initial.wz_dps=0", "initial.alpha_rate_dps=0.5",
                         "initial.beta_offset_deg=0.1")


@pytest.fixture(scope="module", params=[(), SENSED, SAMPLED, NAVIGATED],
                ids=["envelope", "realistic+sensors", "flight_computer", "ins"])
def flown(request):
    """The benchmark scenario (paper_nominal trimmed at 36 km, 3 s: the whole 40° manoeuvre, every
    metric exercised), 16 samples in one chunk of 16 on one device; once as the benchmark flies
    it, once with every random effect of the air on."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from benchmarks import scenario

    extra = request.param
    c = scenario.campaign_config(samples=16, chunk_size=16, extra=extra)
    return c, kernel.compute_rows(c, np.arange(16), devices=1, chunk_size=16), extra


@pytest.mark.slow
def test_bitwise_equal_on_two_devices_on_a_flown_manoeuvre(flown, tmp_path):
    """Two XLA host devices, 16 lanes each (a different per-device batch, so a different
    compiled loop): bitwise the rows of one device. The sin/cos of α, β from the velocity
    components once broke this in the last bits (quickstart sample 37) while the 0.5 s tiny
    campaign above still agreed."""
    c, a, extra = flown
    out = tmp_path / "rows.parquet"
    code = _FLOWN.format(root=str(Path(__file__).resolve().parents[2]), out=str(out),
                         extra=tuple(extra))
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    pd.testing.assert_frame_equal(pd.read_parquet(out), a, check_exact=True)


@pytest.mark.slow
def test_bitwise_equal_across_batches_and_history_on_a_flown_manoeuvre(flown):
    """The tiny campaign above ends before the command; the flown manoeuvre exercises every
    metric. Chunks of 16 and 8, a chunk that starts elsewhere (samples 5…12 alone, as a resumed
    or sharded run computes them) and the history re-run must give bitwise the same rows (an
    unrolled-stage step broke this in the last bits: simulate.STAGE_UNROLL; an unmaterialised
    air-relative trim broke the history re-run)."""
    c, a, extra = flown
    b = kernel.compute_rows(c, np.arange(16), devices=1, chunk_size=8)
    # flown and settled runs, so the metrics are defined (4 of 16 with the 4 ms delay)
    assert (a["status"] == "ok").sum() >= (4 if extra == SAMPLED else 8)
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    part = kernel.compute_rows(c, np.arange(5, 13), devices=1, chunk_size=8)
    pd.testing.assert_frame_equal(part, a.iloc[5:13].reset_index(drop=True), check_exact=True)
    for sid, row, traj in kernel.rerun_samples(c, [0, 3], 100):
        for m in METRIC_COLUMNS:
            assert campaign._same(row[m], a.iloc[sid][m]), (sid, m)
        if extra:  # the air really is random: turbulence and a gust in the history
            assert np.ptp(traj["turb_u_mps"]) > 1.0 and np.ptp(traj["wind_y_mps"]) > 0.0
    if extra:  # and it moves the results: not the envelope world's rows
        assert a["max_wind_mps"].nunique() == len(a)


# --- growing and re-cutting a folder by sample id (issue 28, item 2) -----------------------------

NO_HISTORIES = ["--set", "outputs.histories.first=0", "--set", "outputs.histories.worst=0"]


def _part_ids(out: Path) -> list[list[int]]:
    return [pd.read_parquet(p)["sample_id"].tolist()
            for _, p in sorted(io.list_parts(out / "runs").items())]


@pytest.mark.parametrize("how", ["--samples", "samples:"])
def test_a_folder_grows_by_its_missing_ids_whatever_the_chunk_size(ref, work, capsys, how):
    """16 → 24 samples with the default chunk size (capped at the sample count, so the config
    hash of the folder's cutting differs): only ids 16–23 run, the first 16 rows stay bitwise
    the ones on disk, and the 24 rows are the reference run's (chunk size 8) bitwise. Then
    another --chunk-size re-cuts the folder without running anything."""
    out = work["root"] / f"grow_{how.strip('-:')}"
    y16 = write_yaml(work["root"] / f"grow16_{how.strip('-:')}.yaml",
                     tiny(samples=16, chunk_size=1024))
    assert cli.main(["run", str(y16), "--out", str(out), "--quiet", *NO_HISTORIES]) == 0
    rows16 = read_rows(out)
    if how == "--samples":
        args = ["run", str(y16), "--samples", "24"]
    else:
        args = ["run", str(write_yaml(work["root"] / "grow24.yaml",
                                      tiny(samples=24, chunk_size=1024)))]
    capsys.readouterr()
    assert cli.main([*args, "--out", str(out), "--quiet", *NO_HISTORIES]) == 0, \
        capsys.readouterr().err
    assert "ran 1 chunk(s), 8 samples" in capsys.readouterr().out  # only the missing ids
    assert_rows_equal(read_rows(out).iloc[:16], rows16)
    assert_rows_equal(read_rows(out), ref["rows"])
    assert _part_ids(out) == [list(range(24))]
    assert results.verify(out)[0]
    # another chunk size: the folder is re-cut from its rows, nothing runs, the rows stay
    assert cli.main([*args, "--out", str(out), "--quiet", "--chunk-size", "10",
                     *NO_HISTORIES]) == 0
    assert "ran 0 chunk(s), 0 samples" in capsys.readouterr().out
    assert _part_ids(out) == [list(range(10)), list(range(10, 20)), list(range(20, 24))]
    assert_rows_equal(read_rows(out), ref["rows"])
    ok, lines = results.verify(out)
    assert ok, lines
    assert io.read_json(out / "manifest.json")["chunk_size"] == 10


def test_a_grown_chunk_runs_only_its_new_ids(ref, work):
    """20 → 24 samples with chunk size 8: the old last chunk (ids 16–19) is kept and only ids
    20–23 run (before: the whole chunk re-ran); rows bitwise the reference's."""
    out = work["root"] / "grow_partial"
    campaign.run_campaign(config.campaign_from_dict(tiny(samples=20)), out, quiet=True,
                          histories=False)
    grown = campaign.run_campaign(ref["campaign"], out, quiet=True, histories=False)
    assert grown.complete and grown.samples_run == 4
    assert_rows_equal(read_rows(out), ref["rows"])
    assert results.verify(out)[0]


def test_a_really_different_campaign_is_refused_naming_the_field(ref, work, capsys):
    out = work["root"] / "refuse_field"
    assert cli.main(["run", str(ref["yaml"]), "--out", str(out), "--quiet", *NO_HISTORIES]) == 0
    capsys.readouterr()
    assert cli.main(["run", str(ref["yaml"]), "--out", str(out), "--quiet", "--chunk-size", "5",
                     "--set", "seed=12", "--set", "initial.alt_m=25001", *NO_HISTORIES]) == 2
    err = capsys.readouterr().err
    assert "another campaign" in err and "seed: 11 there, 12 here" in err, err
    assert "initial.alt_m: 25000.0 there, 25001.0 here" in err and "chunk_size" not in err, err
    assert_rows_equal(read_rows(out), ref["rows"])  # nothing touched


# --- outputs made from other rows, and what ran (issue 28, items 3 and 8) ------------------------

def test_a_run_marks_the_outputs_of_other_rows_stale_and_records_what_ran(ref, work, capsys):
    """A report made from 16 rows is marked stale once the folder grew to 24 (banner in
    summary.md, STALE.md, report.json); a `marv simulate --sample` folder inside stays valid
    while the rows are the same, and is marked once --force put another campaign there; a new
    report clears the mark. The manifest and summary.md say what ran: the campaign file, every
    override, the controller."""
    out = work["root"] / "stale"
    y16 = write_yaml(work["root"] / "stale16.yaml", tiny(samples=16))
    assert cli.main(["run", str(y16), "--out", str(out), "--quiet", *NO_HISTORIES]) == 0
    assert cli.main(["report", str(out)]) == 0
    report_dir = out / "report"
    assert not (report_dir / "STALE.md").exists()
    assert cli.main(["simulate", str(y16), "--sample", "3", "--out", str(out / "sample3")]) == 0
    capsys.readouterr()
    assert cli.main(["run", str(y16), "--out", str(out), "--quiet", "--samples", "24",
                     "--set", "controller.loop_closure=zero_rate", *NO_HISTORIES]) == 2  # hashed
    assert cli.main(["run", str(y16), "--out", str(out), "--quiet", "--samples", "24",
                     "--set", "outputs.histories.metric=settling_time_s", *NO_HISTORIES]) == 0
    summary = (report_dir / "summary.md").read_text()
    assert summary.startswith(layout.STALE_MARK) and "made from 16 rows" in summary
    assert "now holds 24 rows" in (report_dir / "STALE.md").read_text()
    assert "24 rows" in io.read_json(report_dir / "report.json")["stale"]
    assert not (out / "sample3" / "STALE.md").exists()  # sample 3's row did not change
    m = io.read_json(out / "manifest.json")
    assert m["campaign_file"] == str(y16)
    assert m["overrides"] == ["outputs.histories.metric=settling_time_s",
                              "outputs.histories.first=0", "outputs.histories.worst=0",
                              "samples=24"]  # every --set in order, then --samples
    assert m["controller"]["kind"] == "tlc" and m["controller"]["loop_closure"] == "bumpless"
    assert cli.main(["report", str(out)]) == 0
    summary = (report_dir / "summary.md").read_text()
    assert not summary.startswith(layout.STALE_MARK) and not (report_dir / "STALE.md").exists()
    assert "made from: 24 rows" in summary and "## What ran" in summary
    assert "`samples=24`" in summary and "kind `tlc`, loop_closure `bumpless`" in summary
    assert cli.main(["run", str(y16), "--out", str(out), "--quiet", "--force", "--set",
                     "seed=12", *NO_HISTORIES]) == 0
    assert "another campaign" in (out / "sample3" / "STALE.md").read_text()
    assert (report_dir / "summary.md").read_text().startswith(layout.STALE_MARK)


# --- small ones (issue 28, item 12) ---------------------------------------------------------------

def test_durations_read_in_human_units_and_a_long_run_warns(ref, work, monkeypatch, capsys):
    """`--samples 100000000` at the tiny campaign's rate: the ETA is in days, not 2 851 020 s;
    a run projected past LONG_RUN_S warns after its first chunk with the rate measured."""
    assert campaign.human_duration(2_851_020.0) == "33 days"
    assert [campaign.human_duration(s) for s in (42.0, 720.0, 12_240.0, 1e9, math.inf)] == [
        "42 s", "12 min", "3.4 h", "32 years", "unknown"]
    campaign._warn_long_run("big", 100_000_000, 8, 0.228)
    assert "100000000 samples at the 35.1 samples/s" in (err := capsys.readouterr().err)
    assert "≈ 33 days more" in err and "Ctrl-C" in err
    campaign._warn_long_run("small", 24, 8, 0.228)  # under an hour: nothing
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(campaign, "LONG_RUN_S", 0.0)
    campaign.run_campaign(ref["campaign"], work["root"] / "long", histories=False)
    assert "tiny: 24 samples at the" in capsys.readouterr().err


def test_the_messages_say_what_happens(ref, work, capsys):
    """A kernel in this process (or stored) is 'loaded', not 'compiling'; a complete folder
    with up-to-date histories re-runs nothing and says nothing about histories."""
    campaign.run_campaign(ref["campaign"], work["root"] / "messages", histories=False)
    err = capsys.readouterr().err
    assert "loading the compiled kernel from the cache" in err and "compiling" not in err, err
    campaign.run_campaign(ref["campaign"], ref["out"])  # all done, histories up to date
    err = capsys.readouterr().err
    assert "re-running" not in err and "compiling" not in err, err


def test_a_history_rerun_that_differs_says_by_how_much(ref, work, monkeypatch):
    import shutil

    out = work["root"] / "hist_differs"
    shutil.copytree(ref["out"] / "runs", out / "runs")
    real = Problem.histories

    def nudged(self, ids, save_every=None):
        for sid, row, traj in real(self, ids, save_every):
            yield sid, {**row, "overshoot_pct": row["overshoot_pct"] + 1e-9}, traj

    monkeypatch.setattr(Problem, "histories", nudged)
    with pytest.warns(RuntimeWarning, match=r"in 1 metric\(s\): overshoot_pct: row [-0-9.e]+, "
                      r"re-run [-0-9.e]+ \(Δ 1e-09, relative"):
        campaign.write_histories(ref["campaign"], out)


_QUICKSTART_TWO_DEVICES = """
import sys
sys.path.insert(0, {root!r})
import numpy as np
from marv_jax.engine import kernel
from marv_jax.scenario import config
c = config.load_campaign({path!r}, ["samples=16", "chunk_size=16"])
kernel.compute_rows(c, np.arange(16), devices=2, chunk_size=16).to_parquet({out!r})
"""


@pytest.mark.slow
def test_the_quickstart_is_bitwise_on_two_devices(tmp_path):
    """The quickstart's first 16 samples (the coning hand-over, the realistic air, full 18 s
    flights) on two XLA devices: bitwise the rows of one. The hand-over's body rates, solved
    before the scan, once differed by an ulp between the two programs (samples 0, 9 and 15 then
    differed in 10 metrics): they are on the closure grid now (simulate.handover_body_rates)."""
    root = Path(__file__).resolve().parents[2]
    path = root / "campaigns/quickstart.yaml"
    c = config.load_campaign(path, ["samples=16", "chunk_size=16"])
    one = kernel.compute_rows(c, np.arange(16), devices=1, chunk_size=16)
    out = tmp_path / "rows.parquet"
    code = _QUICKSTART_TWO_DEVICES.format(root=str(root), path=str(path), out=str(out))
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    pd.testing.assert_frame_equal(pd.read_parquet(out), one, check_exact=True)
