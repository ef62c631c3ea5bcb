"""The store (``marv_jax.store``): a run folder's identity, its part files, finding a results
directory from another working directory, the stored DGSM study. JAX-free throughout (these
tests never start JAX: ``test_the_store_is_jax_free`` checks it in a fresh interpreter)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pandas as pd
import pytest
from support import REPO, make_results

from marv_jax.scenario import config
from marv_jax.store import io, layout, results

QUICKSTART = REPO / "campaigns" / "quickstart.yaml"


def test_a_relative_results_path_is_found_from_a_subfolder(tmp_path, monkeypatch):
    """The notebook runs in notebooks/; its default results path is relative to the repository:
    ``results.load`` looks it up from the working directory's parents."""
    path = make_results(tmp_path / "results" / "camp", 20, histories=False)
    sub = tmp_path / "notebooks"
    sub.mkdir()
    monkeypatch.chdir(sub)
    res = results.load("results/camp")
    assert res.path.resolve() == path.resolve() and len(res.runs) == 20
    with pytest.raises(results.ResultsError):
        results.load("results/no_such_campaign")


def test_config_hash_ignores_operations_and_growth_of_an_mc_campaign():
    c = config.load_campaign(QUICKSTART)
    h = layout.config_hash(c)
    assert len(h) == 64 and h == layout.config_hash(config.load_campaign(QUICKSTART))
    grown = c.model_copy(update={"samples": c.samples * 3})  # mc: sample i depends on (seed, i)
    assert layout.config_hash(grown) == h
    assert layout.config_hash(c.model_copy(update={"seed": c.seed + 1})) != h
    assert layout.n_chunks(grown) == -(-grown.samples // layout.resolve(grown).chunk_size)


def test_part_hash_and_part_matches(tmp_path):
    import numpy as np

    ids = np.arange(4, dtype=np.int64)
    part = tmp_path / "part-00000.parquet"
    io.write_parquet(part, pd.DataFrame({"sample_id": ids, "status": ["ok"] * 4}),
                     metadata={layout.HASH_KEY: "abc"})
    assert layout.part_hash(part) == "abc"
    assert layout.part_matches(part, "abc", ids)
    assert not layout.part_matches(part, "abd", ids)  # another campaign's part
    assert not layout.part_matches(part, "abc", ids[:3])  # other sample ids
    part.write_bytes(b"not parquet")
    assert layout.part_hash(part) is None  # a corrupt part is re-run, not a crash


def test_campaign_from_manifest_checks_the_hash(tmp_path):
    c = config.load_campaign(QUICKSTART)
    manifest = {"campaign": layout.resolved_campaign(c), layout.HASH_KEY: layout.config_hash(c)}
    assert layout.config_hash(layout.campaign_from_manifest(manifest)) == layout.config_hash(c)
    with pytest.raises(config.ConfigError, match="does not match"):
        layout.campaign_from_manifest({**manifest, layout.HASH_KEY: "0" * 64})
    with pytest.raises(config.ConfigError, match="no 'campaign'"):
        layout.campaign_from_manifest({})


def test_load_dgsm_none_stale_and_unreadable(tmp_path):
    path = make_results(tmp_path / "r", 10, histories=False)
    manifest = results.load_manifest(path)
    assert results.load_dgsm(path, manifest) is None  # no study stored
    folder = path / results.DGSM_DIR
    folder.mkdir()
    pd.DataFrame({"input": ["a"], "nu": [1.0]}).to_csv(folder / results.DGSM_INDICES,
                                                        index=False)
    meta = {"metric": "overshoot_pct", layout.HASH_KEY: manifest[layout.HASH_KEY]}
    (folder / results.DGSM_META).write_text(json.dumps(meta))
    table, got = results.load_dgsm(path, manifest)
    assert list(table["input"]) == ["a"] and got["metric"] == "overshoot_pct"
    (folder / results.DGSM_META).write_text(json.dumps({**meta, layout.HASH_KEY: "f" * 64}))
    with pytest.raises(results.ResultsError, match="another campaign"):
        results.load_dgsm(path, manifest)
    (folder / results.DGSM_META).write_text("{not json")
    with pytest.raises(results.ResultsError, match="unreadable"):
        results.load_dgsm(path, manifest)


@pytest.mark.slow
def test_the_store_is_jax_free():
    code = ("import sys\nfrom marv_jax.store import io, layout, results\n"
            "print('jax' in sys.modules)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                       env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["False"]
