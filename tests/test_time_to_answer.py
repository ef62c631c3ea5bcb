"""What the user waits for: a command line that answers before JAX starts, the
persistent compilation cache, histories without a second compile after the sweep, and the
early exit of a chunk whose runs have all failed.

The import checks run in fresh interpreters (``subprocess``): this test process has imported
JAX long ago.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
import yaml
from support import make_results

from marv_jax.numerics import integrate

ROOT = Path(__file__).resolve().parents[1]
_EXACT = 0.0  # the same program on the same inputs: bitwise


def _python(code: str, env: dict | None = None, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=cwd, env={**os.environ, **(env or {})}, timeout=600)


def _jax_free(argv: list[str], env: dict | None = None) -> tuple[int, bool, str]:
    """(exit code, whether JAX was imported, stderr) of ``marv ARGV`` in a fresh interpreter."""
    code = ("import sys\nfrom marv_jax import cli\n"
            f"try:\n    rc = cli.main({argv!r})\nexcept SystemExit as e:\n    rc = e.code\n"
            "print('RESULT', rc, 'jax' in sys.modules)\n")
    r = _python(code, env)
    line = [x for x in r.stdout.splitlines() if x.startswith("RESULT")]
    assert line, r.stderr[-2000:]
    _, rc, imported = line[-1].split()
    return int(rc), imported == "True", r.stderr


def test_help_and_validation_errors_do_not_start_jax(tmp_path):
    """``marv --help`` and a campaign refused at the YAML boundary answer without JAX."""
    rc, imported, _ = _jax_free(["--help"])
    assert rc == 0 and not imported
    bad = tmp_path / "bad.yaml"
    text = (ROOT / "campaigns" / "quickstart.yaml").read_text().replace("samples: 64",
                                                                        "samples: 64\nbogus: 1")
    bad.write_text(text)
    rc, imported, err = _jax_free(["run", str(bad), "--out", str(tmp_path / "out")])
    assert rc == 2 and not imported
    assert "bogus" in err and "line" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_store_commands_do_not_start_jax(tmp_path):
    """``marv check``, ``marv verify`` and ``marv report`` read the store only."""
    res = make_results(tmp_path / "res", 120, histories=True)
    bounds = tmp_path / "b.yaml"
    bounds.write_text(yaml.safe_dump({"bounds": [
        {"metric": "overshoot_pct", "statistic": "max", "limit": 10.0}]}))
    for argv in (["check", str(res), "--bounds", str(bounds)], ["verify", str(res)],
                 ["report", str(res), "--out", str(tmp_path / "rep")]):
        rc, imported, err = _jax_free(argv)
        assert rc == 0, (argv, err[-1500:])
        assert not imported, argv


def test_the_model_types_and_the_schema_are_jax_free():
    r = _python("import sys\nimport marv_jax, marv_jax.model.types, marv_jax.scenario.config\n"
                "import marv_jax.model.columns\n"
                "from marv_jax.scenario import config\n"
                "config.load_campaign('campaigns/quickstart.yaml')\n"
                "print('jax' in sys.modules)\n"
                "import jax\n"
                "from marv_jax.model.types import Params\n"
                "print(len(jax.tree_util.tree_leaves(Params())) > 50, "
                "jax.config.jax_enable_x64)\n")
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["False", "True", "True"]  # registered after the fact; x64 on


_TINY = ["samples=16", "chunk_size=8", "sim.duration_s=0.5", "outputs.histories.first=2",
         "outputs.histories.worst=2"]


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """The same tiny campaign run twice into two folders, with one fresh cache folder."""
    tmp = tmp_path_factory.mktemp("cache")
    env = {"MARV_CACHE_DIR": str(tmp / "jaxcache")}
    outs = []
    for k in range(2):
        out = tmp / f"run{k}"
        sets = sum((["--set", s] for s in _TINY), [])
        r = subprocess.run([sys.executable, "-m", "marv_jax.cli", "run",
                            "campaigns/quickstart.yaml", "--out", str(out), "--quiet",
                            "--devices", "1", *sets], capture_output=True, text=True,
                           cwd=ROOT, env={**os.environ, **env}, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
        outs.append(out)
    return tmp, outs


@pytest.mark.slow
def test_a_second_run_loads_its_kernels_from_the_cache(two_runs):
    tmp, (first, second) = two_runs
    t1 = json.loads((first / "manifest.json").read_text())["timings"]
    t2 = json.loads((second / "manifest.json").read_text())["timings"]
    assert t1["cache"] == {"sweep": "miss", "history": "miss",
                           "export": {"sweep": "miss", "history": "miss"}}
    # The second run loads both exported programs (no trace) and their compiled executables.
    assert t2["cache"] == {"sweep": "hit", "history": "hit",
                           "export": {"sweep": "hit", "history": "hit"}}
    assert len(list((tmp / "jaxcache" / "marv_export").glob("*.bin"))) == 2
    assert t1["cache_dir"] == t2["cache_dir"] == str(tmp / "jaxcache")
    assert any((tmp / "jaxcache").iterdir())
    # A loaded program is the compiled one: the same rows and histories, bitwise.
    a = pd.read_parquet(first / "runs").sort_values("sample_id").reset_index(drop=True)
    b = pd.read_parquet(second / "runs").sort_values("sample_id").reset_index(drop=True)
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    ha, hb = (pd.read_parquet(p / "histories.parquet") for p in (first, second))
    pd.testing.assert_frame_equal(ha, hb, check_exact=True)


@pytest.mark.slow
def test_no_cache_leaves_the_cache_off(tmp_path):
    out = tmp_path / "nc"
    sets = sum((["--set", s] for s in _TINY[:3]), [])
    r = subprocess.run([sys.executable, "-m", "marv_jax.cli", "run", "campaigns/quickstart.yaml",
                        "--out", str(out), "--quiet", "--devices", "1", "--no-cache", *sets,
                        "--set", "outputs.histories.first=0", "--set",
                        "outputs.histories.worst=0"],
                       capture_output=True, text=True, cwd=ROOT, timeout=600,
                       env={**os.environ, "MARV_CACHE_DIR": str(tmp_path / "never")})
    assert r.returncode == 0, r.stderr[-2000:]
    timings = json.loads((out / "manifest.json").read_text())["timings"]
    assert timings["cache_dir"] == "off"
    assert timings["cache"] == {"sweep": "off", "export": {"sweep": "off"}}  # traced, not exported
    assert not (tmp_path / "never").exists()


# --- early exit (integrate's ``done``) -------------------------------------------------------

def _growth(p, x, t, c):
    return {"y": p * x["y"]}, {"y": x["y"]}


def _post(p, x, x_next, out, c, t):
    """A terminal status: |y| > 10 freezes the run (like simulate.post_step); counts steps."""
    alive = c["alive"] & ~(jnp.abs(x_next["y"]) > 10.0)
    x_next = jax.tree_util.tree_map(lambda n, o: jnp.where(alive, n, o), x_next, x)
    return x_next, {"alive": alive, "steps": c["steps"] + 1}


def _integrate(rates, done, n_steps=1000):
    def one(p):
        x, c, _, _ = integrate.integrate(_growth, _post, p, {"y": jnp.asarray(1.0)},
                                         {"alive": jnp.asarray(True),
                                          "steps": jnp.asarray(0)},
                                         dt=0.01, n_steps=n_steps, done=done, done_axis="lanes")
        return x["y"], c["alive"], c["steps"]
    return jax.jit(jax.vmap(one, axis_name="lanes"))(jnp.asarray(rates))


def test_early_exit_stops_a_batch_once_every_run_is_done():
    """ẏ = p·y from 1 fails at |y| > 10 (t = ln 10 / p). With ``done`` (reduced over the
    vmapped axis) a batch whose runs all failed stops within one block of the last failure,
    every lane having stepped as often; the frozen states are the scan's, bitwise."""
    done = lambda c: ~c["alive"]  # noqa: E731
    fast = [4.0, 5.0, 6.0, 8.0]  # all fail by t ≈ 0.58 s (58 steps)
    y0, alive0, steps0 = _integrate(fast, None)
    y1, alive1, steps1 = _integrate(fast, done)
    np.testing.assert_array_equal(np.asarray(y0), np.asarray(y1))
    assert not np.any(alive0) and not np.any(alive1)
    assert np.all(np.asarray(steps0) == 1000)
    assert np.all(np.asarray(steps1) == integrate.exit_block(1000))  # one block, not 1000
    slow = [4.0, 0.5, 5.0, 6.0]  # the last fails at t ≈ 4.6 s: every lane steps 2 blocks
    y0, _, _ = _integrate(slow, None)
    y1, _, steps1 = _integrate(slow, done)
    np.testing.assert_array_equal(np.asarray(y0), np.asarray(y1))
    assert np.all(np.asarray(steps1) == 2 * integrate.exit_block(1000))
    mixed = [4.0, 0.1, 5.0, 6.0]  # one run never fails: the batch runs to the end
    y0, _, _ = _integrate(mixed, None)
    y1, _, steps1 = _integrate(mixed, done)
    assert np.max(np.abs(np.asarray(y0) - np.asarray(y1))) <= _EXACT
    assert np.all(np.asarray(steps1) == 1000)


def test_exit_block_divides_the_run():
    """The early-exit block divides the step count (no padded block: the full scan's step
    body), or there is no early exit (0) when no divisor is large enough."""
    assert integrate.exit_block(18000) == integrate.EXIT_BLOCK
    assert integrate.exit_block(3000) == integrate.EXIT_BLOCK
    assert integrate.exit_block(120) == 120  # one block
    assert integrate.exit_block(1001) == 143  # 7 · 11 · 13
    assert integrate.exit_block(10007) == 0  # a prime: the full scan
    for n in (500, 1000, 2750, 12345, 18000):
        k = integrate.exit_block(n)
        assert k == 0 or n % k == 0


def test_simulate_validates_before_jax_starts(tmp_path):
    """Issue 28 item 12: `marv simulate` refuses a bad scenario, a bad sample id of a campaign
    and an unwritable --out before importing JAX (like `marv run`)."""
    bad = tmp_path / "bad.yaml"
    bad.write_text((ROOT / "campaigns" / "paper_nominal.yaml").read_text() + "\nbogus: 1\n")
    rc, imported, err = _jax_free(["simulate", str(bad), "--out", str(tmp_path / "o")])
    assert rc == 2 and not imported and "bogus" in err, err
    rc, imported, err = _jax_free(["simulate", str(ROOT / "campaigns" / "quickstart.yaml"),
                                   "--sample", "99999", "--out", str(tmp_path / "o")])
    assert rc == 2 and not imported and "99999" in err, err
    assert not (tmp_path / "o").exists()
