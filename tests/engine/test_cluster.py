"""Campaigns on a Dask cluster and the job-array path of the README.

One 2-process LocalCluster (one thread, one JAX device per worker) serves the Dask tests; its
workers and this process share the persistent compilation cache (``marv_jax.engine.cache``) in a
temporary folder, so a kernel is compiled about once. The campaign is test_campaign's tiny one
(0.5 s of flight) with 64 samples in chunks of 8. Tolerance everywhere: none — rows are
compared bitwise (a sample's row must not depend on what ran it: the chunk size, the worker,
a retry).

The Dask tests skip when ``distributed`` is not installed (the ``[cluster]`` extra); the README
job-array test does not need it.
"""

from __future__ import annotations

import copy
import glob
import json
import os
import re
import shlex
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from support import TINY, assert_rows_equal, read_rows, write_yaml

from marv_jax import cli
from marv_jax.engine import campaign
from marv_jax.scenario import config
from marv_jax.store import io, results

REPO = Path(__file__).resolve().parents[2]
CAMPAIGN = {**copy.deepcopy(TINY), "name": "tiny64", "samples": 64}


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """The campaign, its local reference run (rows and histories) and a compilation cache in a
    temporary folder that the worker processes inherit (``MARV_CACHE_DIR``)."""
    from marv_jax.engine import cache

    root = tmp_path_factory.mktemp("cluster")
    previous_env = {k: os.environ.get(k) for k in ("MARV_CACHE_DIR", "XLA_FLAGS")}
    previous_dir = cache.ensure_configured()
    os.environ["MARV_CACHE_DIR"] = str(root / "jax_cache")
    cache.configure(True, root / "jax_cache")
    # JAX's cache key hashes $XLA_FLAGS: compile here under the workers' flags, so that they
    # load these kernels instead of compiling them (a speed-up only: rows do not depend on it)
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=1"
    path = write_yaml(root / "tiny64.yaml", CAMPAIGN)
    c = config.load_campaign(path)
    local = root / "local"
    assert campaign.run_campaign(c, local, quiet=True, devices=1).complete
    yield {"root": root, "yaml": path, "campaign": c, "local": local, "rows": read_rows(local),
           "histories": pd.read_parquet(local / "histories.parquet")}
    for k, v in previous_env.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    cache.configure(previous_dir is not None, previous_dir)


@pytest.fixture(scope="module")
def client(base):
    pytest.importorskip("distributed")
    import logging

    from distributed import Client, LocalCluster

    from marv_jax.engine import cluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None, env=cluster.worker_env(1),
                      silence_logs=logging.ERROR) as lc, Client(lc) as cl:
        yield cl


def _pids(cl) -> dict:
    """Worker address → (tasks executing now, process id)."""
    return cl.run(lambda dask_worker: (dask_worker.state.executing_count, os.getpid()))


@pytest.mark.slow
def test_two_workers_give_the_local_rows_manifest_and_histories(base, client):
    from marv_jax.engine import cluster

    out = base["root"] / "dask"
    res = cluster.run_campaign_dask(base["campaign"], out, client=client, quiet=True)
    assert res.complete and res.chunks_run == 8 and res.samples_run == 64
    assert sorted(io.list_parts(out / "runs")) == list(range(8))
    assert_rows_equal(read_rows(out), base["rows"])
    pd.testing.assert_frame_equal(pd.read_parquet(out / "histories.parquet"),
                                  base["histories"], check_exact=True)
    for k, p in io.list_parts(out / "runs").items():  # the local sweep's part metadata
        assert io.parquet_metadata(p) == io.parquet_metadata(base["local"] / "runs" / p.name), k
    m = io.read_json(out / "manifest.json")
    assert m["status"] == "complete" and m["config_hash"] == res.config_hash
    assert m["executor"]["kind"] == "dask" and len(m["executor"]["tasks"]) == 8
    assert m["devices"] == {"count": 1, "per": "worker", "workers": m["devices"]["workers"]}
    assert 1 <= len(m["devices"]["workers"]) <= 2 and m["kernel"]["batch"] == 8
    assert m["timings"]["samples_per_s"] > 0
    assert results.verify(out)[0]
    # run again: every chunk is there, nothing is submitted
    again = cluster.run_campaign_dask(base["campaign"], out, client=client, quiet=True)
    assert again.complete and again.chunks_run == 0


@pytest.mark.slow
def test_a_worker_killed_mid_chunk_loses_and_duplicates_nothing(base, client, capsys):
    """Chunks of 16 (a kernel the workers have not compiled: their first task takes seconds),
    one worker SIGKILLed while it executes a task: the scheduler re-runs it elsewhere (the
    nanny restarts the worker). Rows bitwise the local run's (chunk size 8)."""
    from marv_jax.engine import cluster

    c = config.load_campaign(base["yaml"], ["chunk_size=16"])
    out = base["root"] / "killed"
    killed: dict = {}

    def kill_a_busy_worker():
        deadline = time.time() + 120
        while time.time() < deadline:
            busy = [(a, pid) for a, (n, pid) in _pids(client).items() if n]
            if busy:
                killed["address"], killed["pid"] = busy[0]
                os.kill(killed["pid"], signal.SIGKILL)
                return
            time.sleep(0.01)

    killer = threading.Thread(target=kill_a_busy_worker, daemon=True)
    killer.start()
    res = cluster.run_campaign_dask(c, out, client=client, quiet=True, histories=False)
    killer.join(timeout=5)
    assert killed, "no worker was seen executing a task"
    assert res.complete and res.samples_run == 64
    tasks = io.read_json(out / "manifest.json")["executor"]["tasks"]
    assert sorted(t["chunk"] for t in tasks) == [0, 1, 2, 3]  # each chunk reported once
    assert killed["pid"] not in {t["pid"] for t in tasks}  # its task finished elsewhere
    assert sorted(io.list_parts(out / "runs")) == [0, 1, 2, 3]
    assert not [p for p in (out / "runs").iterdir() if p.name.startswith(".")]
    assert_rows_equal(read_rows(out), base["rows"])
    capsys.readouterr()
    assert cli.main(["verify", str(out)]) == 0
    assert capsys.readouterr().out.startswith("ok: 64 samples in 4 part file(s)")


def test_a_chunk_whose_valid_part_exists_is_not_recomputed(base):
    """The task after a worker died between its rename and its reply: the part is there and
    valid, the retry keeps it. A missing or foreign part is computed (in this process: the
    task function is plain Python)."""
    pytest.importorskip("distributed")
    from marv_jax.engine import cluster

    out = base["root"] / "retry"
    io.remove_paths(out)
    (out / "runs").mkdir(parents=True)
    for p in (base["local"] / "runs").iterdir():
        io.copy_file(p, out / "runs" / p.name)
    spec = cluster.campaign_spec(base["campaign"])
    part = io.part_path(out / "runs", 3)
    before = part.stat().st_mtime_ns
    assert cluster.run_chunk(spec, str(out), 3)["skipped"]
    assert part.stat().st_mtime_ns == before
    part.unlink()
    got = cluster.run_chunk(spec, str(out), 3)
    assert not got["skipped"] and got["samples"] == 8
    assert_rows_equal(read_rows(out), base["rows"])
    # a campaign grown in place (mc: the same config hash, more samples) is not taken for the
    # smaller one this worker process saw first (it once was: chunk 7 of 64 had no samples)
    small = cluster.campaign_spec(config.load_campaign(base["yaml"], ["samples=40"]))
    assert small["config_hash"] == spec["config_hash"] and small["key"] != spec["key"]
    assert cluster.run_chunk(small, str(out), 3)["skipped"]  # samples 24…31 in both
    io.part_path(out / "runs", 7).unlink()
    assert cluster.run_chunk(spec, str(out), 7)["samples"] == 8
    assert_rows_equal(read_rows(out), base["rows"])
    # a task of another marv_jax version (its campaign does not hash to the client's) refuses
    with pytest.raises(RuntimeError, match="same marv_jax version"):
        cluster.run_chunk({**spec, "config_hash": "0" * 64}, str(out), 3)


@pytest.mark.slow
def test_cli_dask_workers_runs_and_resumes(base, capsys):
    """`marv run --dask-workers 1` into the folder of a 32-sample run grows it to 64 (an mc
    campaign grows in place) and prints samples/s and the dashboard address."""
    pytest.importorskip("distributed")
    out = base["root"] / "cli"
    args = ["run", str(base["yaml"]), "--out", str(out), "--set", "outputs.histories.first=0",
            "--set", "outputs.histories.worst=0"]
    assert cli.main([*args, "--samples", "32", "--quiet"]) == 0
    capsys.readouterr()
    assert cli.main([*args, "--dask-workers", "1"]) == 0
    cap = capsys.readouterr()
    assert "dashboard http" in cap.err and "4 chunk(s) on the Dask cluster" in cap.err
    assert re.search(r"complete: 8/8 chunks .*ran 4 chunk\(s\), 32 samples, [0-9.]+ samples/s",
                     cap.out), cap.out
    assert_rows_equal(read_rows(out), base["rows"])
    assert cli.main(["verify", str(out)]) == 0
    m = io.read_json(out / "manifest.json")  # what ran (issue 28 item 8), as `marv run` says
    assert m["overrides"] == ["outputs.histories.first=0", "outputs.histories.worst=0"]
    assert m["campaign_file"] == str(base["yaml"]) and m["controller"]["kind"] == "tlc"


@pytest.mark.slow
def test_cli_scheduler_address_of_a_running_cluster(base, client, capsys):
    """`marv run --scheduler tcp://…` (the address of the running LocalCluster: its workers
    hold the kernel already) and its JSON file form."""
    out = base["root"] / "address"
    args = ["run", str(base["yaml"]), "--out", str(out), "--set", "outputs.histories.first=0",
            "--set", "outputs.histories.worst=0", "--quiet"]
    address = client.scheduler.address
    assert cli.main([*args, "--samples", "40", "--scheduler", address]) == 0
    assert "ran 5 chunk(s), 40 samples" in capsys.readouterr().out
    info = base["root"] / "scheduler.json"
    info.write_text(json.dumps({"address": address}))
    assert cli.main([*args, "--scheduler", str(info)]) == 0  # grows 40 → 64 samples
    assert "ran 3 chunk(s), 24 samples" in capsys.readouterr().out
    assert io.read_json(out / "manifest.json")["executor"]["scheduler"] == address
    assert_rows_equal(read_rows(out), base["rows"])


def test_without_distributed_the_dask_flags_exit_2_with_the_install_hint(base, monkeypatch,
                                                                          capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` fails
    out = base["root"] / "no_dask"
    assert cli.main(["run", str(base["yaml"]), "--dask-workers", "2", "--out", str(out)]) == 2
    assert 'pip install -e ".[cluster]"' in capsys.readouterr().err
    assert not out.exists()


def test_unreachable_scheduler_exits_2_naming_it_and_writes_nothing(base, capsys):
    pytest.importorskip("distributed")
    out = base["root"] / "nowhere"
    address = "tcp://127.0.0.1:9"  # the discard port: nothing listens
    t0 = time.perf_counter()
    assert cli.main(["run", str(base["yaml"]), "--scheduler", address, "--scheduler-timeout",
                     "2", "--out", str(out)]) == 2
    elapsed = time.perf_counter() - t0
    assert address in capsys.readouterr().err
    assert elapsed < 15, elapsed  # the 2 s timeout plus the client's set-up, with margin
    assert not out.exists()
    # both flags at once is bad input too
    assert cli.main(["run", str(base["yaml"]), "--scheduler", address, "--dask-workers", "2",
                     "--out", str(out)]) == 2
    assert not out.exists()


def test_jobqueue_config_renders_slurm_and_pbs_job_scripts():
    """docs/cluster/jobqueue.yaml: one job per node, one-threaded, one-device worker
    processes (what docs/cluster.md promises), for SLURMCluster and PBSCluster."""
    pytest.importorskip("dask_jobqueue")
    import dask.config
    from dask_jobqueue.pbs import PBSJob
    from dask_jobqueue.slurm import SLURMJob

    ours = yaml.safe_load((REPO / "docs" / "cluster" / "jobqueue.yaml").read_text())
    merged = dask.config.merge(dask.config.config, ours)
    with dask.config.set({"jobqueue": merged["jobqueue"]}):
        for job, head in ((SLURMJob, "#SBATCH --cpus-per-task=16"),
                          (PBSJob, "#PBS -l select=1:ncpus=16")):
            script = job(scheduler="tcp://10.0.0.1:8786", name="marv").job_script()
            assert head in script
            assert "export XLA_FLAGS=--xla_force_host_platform_device_count=1" in script
            assert "--nthreads 1" in script and "--nworkers 16" in script
            assert "tcp://10.0.0.1:8786" in script


def _readme_job_array() -> list[str]:
    text = (REPO / "README.md").read_text()
    block = text.split("**Scale-out.**", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    return [line.split("  #")[0].strip() for line in block.strip().splitlines()
            if line.strip() and not line.startswith("#")]


@pytest.mark.slow
def test_readme_job_array_sequence(base, tmp_path, monkeypatch, capsys):
    """The README's Slurm-array commands, run as written (the array's tasks one after the
    other, 2 instead of 8, this campaign instead of the paper's): the merged folder verifies,
    the last `marv run` adds the histories only, and the rows are the local run's."""
    sbatch, *rest = _readme_job_array()
    assert sbatch.startswith("sbatch --array=0-7 --wrap ")
    wrap = shlex.split(sbatch)[-1]
    monkeypatch.chdir(tmp_path)
    for k in range(2):
        line = (wrap.replace("$SLURM_ARRAY_TASK_ID", str(k)).replace("/8", "/2")
                .replace("campaigns/paper_dispersion.yaml", str(base["yaml"])))
        argv = shlex.split(line)
        assert argv[0] == "marv"
        assert cli.main(argv[1:]) == 0
    for line in rest:
        for command in line.split("&&"):
            argv = []
            for word in shlex.split(command.replace("campaigns/paper_dispersion.yaml",
                                                    str(base["yaml"]))):
                argv += sorted(glob.glob(word)) if "*" in word else [word]
            assert argv[0] == "marv"
            assert cli.main(argv[1:]) == 0, command
    merged = tmp_path / "results" / "paper_dispersion"
    assert_rows_equal(read_rows(merged), base["rows"])
    pd.testing.assert_frame_equal(pd.read_parquet(merged / "histories.parquet"),
                                  base["histories"], check_exact=True)
    assert io.read_json(merged / "manifest.json")["status"] == "complete"
    assert np.array_equal(read_rows(merged)["sample_id"], np.arange(64))
    capsys.readouterr()
