"""Autopilot plug-ins (docs/autopilot.md, issue 29 item 1): the protocol, the built-ins through
it, a plug-in of this folder (``plugin_laws``) flown by the engine, dispersed, linearised by the
margins, refused by the sampled flight computer when it has a state, bad input as ConfigError
(exit 2) naming the key, and the export cache's key holding the plug-in's code."""

from __future__ import annotations

import importlib
import json
import os
import re
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import support

from marv_jax.engine import cache, kernel
from marv_jax.engine.problem import Problem
from marv_jax.model import autopilot, simulate
from marv_jax.model.types import ControllerKind
from marv_jax.scenario import config

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
NOMINAL = ROOT / "campaigns" / "paper_nominal.yaml"
SHORT = ["initial.alt_m=36000", "sim.duration_s=2.5"]
PID = ["controller.kind=plugin", "controller.entry=plugin_laws:RollPID"]

_EXACT = 0.0  # the same program on the same inputs: bitwise
_STEADY_DEG = 2.0  # the PID's tracking is loose (no feed-forward): |final error| below this, °


def _scenario(*sets):
    return config.load_scenario(NOMINAL, [*SHORT, *sets])


def _tiny_plugin(**changes):
    d = support.tiny(**changes)
    d["controller"] = {"kind": "plugin", "entry": "plugin_laws:RollPID",
                       "gains": {"k_p": 2500.0, "k_d": 80.0}}
    return d


# --- the protocol and the built-ins -----------------------------------------------------------

# The digests (support.rows_digest) of the quickstart's first 4 rows (full
# flights) with each built-in kind but tlc (pinned there), computed on 2026-12-24 at 8b208be:
# the commit before the protocol, whose if-chains the registry replaced. Pinned so that the
# built-ins through the protocol stay bitwise the laws before it. Re-pinned once, on purpose
# (2026-12-24, issue 30 item 2), when the maxima came from each step's dense output and the
# gust's altitude onset was interpolated (docs/model.md §3c, §10): with the gust off, the rows
# before and after that change differ in the nine maxima and wind-at-command columns only
# (the new maxima ≥ the sampled ones), the other 51 columns bit for bit (CHANGELOG); and
# again when the quickstart's step became 2 ms (benchmarks/step_choice.py); and tlc_dob and
# tlc_tvb once more when the times at a limit were interpolated between the steps
# (docs/model.md §10, CHANGELOG 2026-12-25 15:00: only their `rate_limit_time_s` moved, every
# other column bitwise 375f609's; pd and pd_500hz never reach the rate limit here: unchanged).
_BUILT_IN_ROWS = {
    "tlc_dob": (["controller.kind=tlc_dob"],
                "5bfda93c4d78af406ab42b8476286277406dda343ad86d99ff1cd53c4aadfb79"),
    "tlc_tvb": (["controller.bandwidth=dynamic_pressure"],
                "a31ff8eb39dfba9f07e7409407661ff5fa0b73ffa33bc5ec126c038c529b61f4"),
    "pd": (["controller.kind=pd"],
           "80e32c8a9c2595d92c90284161c252bf4d75a10a2cde0e068961706c301e2a27"),
    "pd_500hz": (["controller.kind=pd", "controller.rate_hz=500"],
                 "2389b1d5ae975e09495f2a1853508513782f734ea6659ff929df7e035d1bc3db"),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(_BUILT_IN_ROWS))
def test_the_built_ins_rows_are_those_before_the_protocol(name):
    sets, pinned = _BUILT_IN_ROWS[name]
    c = config.load_campaign(ROOT / "campaigns" / "quickstart.yaml",
                             ["samples=4", "chunk_size=4", *sets])
    rows = kernel.compute_rows(c, np.arange(4), devices=1)
    assert support.rows_digest(rows.sort_values("sample_id").reset_index(drop=True)) == pinned


def test_the_built_ins_are_autopilots_of_the_protocol():
    """Every closed-loop built-in kind maps to an object of the protocol (the registry replaces
    the if-chains); tlc_dob's observer is its own 2-state; open_loop has no law."""
    kinds = {k for k in ControllerKind if k not in (ControllerKind.OPEN_LOOP,
                                                   ControllerKind.PLUGIN)}
    assert set(autopilot.BUILT_IN) == kinds
    for law in autopilot.BUILT_IN.values():
        assert isinstance(law, autopilot.Autopilot)
        assert config.protocol_problem(law) is None
    assert autopilot.BUILT_IN[ControllerKind.TLC_DOB].n_states == 2
    assert autopilot.BUILT_IN[ControllerKind.TLC].n_states == 0


def test_a_plugin_loads_with_its_gains_as_array_leaves():
    sc = _scenario(*PID, "controller.gains={k_p: 1600.0}")
    p = config.to_params(sc, jnp.float64)
    k = p.controller
    assert k.kind == ControllerKind.PLUGIN and type(k.plugin).__name__ == "RollPID"
    assert float(k.gains.k_p) == 1600.0 and float(k.gains.k_d) == 80.0  # given, then default
    assert all(isinstance(leaf, jax.Array) and leaf.shape == ()
               for leaf in jax.tree_util.tree_leaves(k.gains))
    # the same static object each load: no retrace between two loads
    assert config.to_params(sc, jnp.float64).controller.plugin is k.plugin
    # the resolved scenario names the entry and the gains (the run's identity)
    assert config.resolved_dict(sc)["controller"]["entry"] == "plugin_laws:RollPID"
    # and a built-in's resolved scenario is as before the keys existed
    assert "entry" not in config.resolved_dict(_scenario())["controller"]


def test_a_plugin_flies_its_state_integrated_by_the_rk4():
    """The PID flies the nominal 40° manoeuvre; its integrator state is ctrl[4] (after the four
    reference-filter states), at 0 at t = 0 (bumpless) and moving in flight."""
    p = config.to_params(_scenario(*PID), jnp.float64)
    x0, _ = simulate.start(p)
    assert x0.ctrl.shape == (5,) and float(x0.ctrl[4]) == 0.0
    m, status = jax.device_get(simulate.run(p))[:2]
    assert int(status) == 0
    assert np.isfinite(m["final_error_deg"]) and abs(m["final_error_deg"]) < _STEADY_DEG
    assert m["peak_mass_offset_m"] > 0.0


# --- the engine, the margins, the flight computer ----------------------------------------------

def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(HERE), env.get("PYTHONPATH", "")])
    return env


@pytest.mark.slow
def test_marv_run_flies_a_plugin_campaign_with_a_dispersed_gain(tmp_path):
    """``marv run`` of the tiny campaign with the PID and a grid over controller.gains.k_p:
    every run ok, the gain's column in the rows holds the grid's values."""
    data = _tiny_plugin(samples=8, chunk_size=8)
    data["dispersions"] = data["dispersions"][:1] + [
        {"path": "controller.gains.k_p", "dist": "choice", "values": [1600.0, 2500.0]}]
    camp = support.write_yaml(tmp_path / "c.yaml", data)
    res = support.marv("run", str(camp), "--out", str(tmp_path / "out"), "--quiet",
                       "--devices", "1", env=_env())
    assert res.returncode == 0, res.stderr[-3000:]
    rows = support.read_rows(tmp_path / "out")
    assert (rows["status"].astype(str) == "ok").all()
    assert set(rows["controller.gains.k_p"]) == {1600.0, 2500.0}
    by_gain = rows.groupby("controller.gains.k_p")["peak_mass_offset_m"].mean()
    assert by_gain[1600.0] != by_gain[2500.0]  # the dispersed gain reaches the law
    # the manifest says which law flew (issue 29 item 6), and the report names it
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    ap = manifest["autopilot"]
    assert ap["built_in"] is False and ap["object"] == "plugin_laws:RollPID"
    assert ap["version"] is None  # a module on the path, not an installed distribution
    assert re.fullmatch(r"[0-9a-f]{64}", ap["code_sha256"])
    from marv_jax.analysis.report import what_ran_markdown
    assert any("Autopilot: the plug-in `plugin_laws:RollPID`" in line
               for line in what_ran_markdown(manifest))


def test_a_plugin_gain_is_set_per_sample_by_the_plant():
    """The plant (the engine's seam) sets a dispersed gain as a batched leaf: what a grid,
    choice or uniform dispersion writes is what the law reads."""
    data = _tiny_plugin()
    data["dispersions"] = [{"path": "controller.gains.k_p", "dist": "uniform", "low": 1000.0,
                            "high": 3000.0}]
    plant = Problem(config.campaign_from_dict(data))
    assert plant.attrs == [(("controller", "gains", "k_p"), 1.0)]
    assert plant.in_axes.controller.gains.k_p == 0 and plant.in_axes.controller.gains.k_d is None
    p = plant.params([jnp.asarray([1234.0, 2345.0])])
    np.testing.assert_array_equal(p.controller.gains.k_p, [1234.0, 2345.0])


@pytest.mark.slow
def test_margins_linearise_through_the_plugin():
    """``marv margins``' Python path on the PID: the law's integrator state is one of the
    loop's (``_observer_indices``), and the loop has finite margins."""
    from marv_jax.studies import margins

    p = config.to_params(_scenario(*PID), jnp.float64)
    tr = margins.fly(p)
    x = jax.tree_util.tree_map(lambda a: a[0], tr.states)
    assert margins._observer_indices(x).size == 1
    out = margins.loop_margins(tr, at_time=1.0)
    assert np.isfinite(out["pm_deg"]) and np.isfinite(out["gm_db"])
    assert out["closed_loop_unstable"] == 0  # the linearised PID loop is stable there


@pytest.mark.slow
def test_marv_margins_cli_takes_a_plugin():
    res = support.marv("margins", str(NOMINAL), *sum((["--set", s] for s in SHORT + PID), []),
                       "--at-time", "1.0", env=_env())
    assert res.returncode == 0, res.stderr[-3000:]
    assert "PM" in res.stdout or "pm" in res.stdout.lower()


def test_a_sampled_flight_computer_refuses_a_plugin_with_state_and_runs_one_without():
    with pytest.raises(config.ConfigError, match=r"controller\.rate_hz.*1 continuous states"):
        _scenario(*PID, "controller.rate_hz=500")
    sc = _scenario("controller.kind=plugin", "controller.entry=plugin_laws:RollPD",
                   "controller.rate_hz=500", "controller.delay_s=0.002")
    m, status = jax.device_get(simulate.run(config.to_params(sc, jnp.float64)))[:2]
    assert int(status) == 0 and abs(m["final_error_deg"]) < _STEADY_DEG


# --- bad input -----------------------------------------------------------------------------------

@pytest.mark.parametrize(("sets", "match"), [
    (["controller.entry=no_such_module_xyz:Law"],
     r"controller\.entry.*cannot import module 'no_such_module_xyz'"),
    (["controller.entry=plugin_laws:Missing"], r"controller\.entry.*no attribute 'Missing'"),
    (["controller.entry=not_an_entry_point"], r"controller\.entry.*marv_jax\.autopilots"),
    (["controller.entry=plugin_laws:NoStep"], r"controller\.entry.*not an autopilot.*'step'"),
    (["controller.entry=plugin_laws:RollPID", "controller.gains={k_q: 1.0}"],
     r"controller\.gains\.k_q.*unknown gain 'k_q'"),
    (["controller.entry=plugin_laws:RollPID", "controller.gains={k_p: fast}"],
     r"controller\.gains\.k_p"),
    (["controller.entry=plugin_laws:RollPID", "controller.gains={k_p: true}"],
     r"controller\.gains\.k_p"),
    ([], r"controller\.entry.*needs controller\.entry"),
])
def test_bad_plugin_input_is_a_config_error_naming_the_key(sets, match):
    with pytest.raises(config.ConfigError, match=match):
        _scenario("controller.kind=plugin", *sets)


def test_an_entry_point_of_the_group_names_a_plugin(monkeypatch):
    """``entry: NAME`` finds the entry point NAME of the group ``marv_jax.autopilots`` (what an
    installed package declares in its pyproject.toml)."""
    import importlib.metadata as md

    ep = md.EntryPoint(name="roll_pid", value="plugin_laws:RollPID",
                       group=config.ENTRY_POINT_GROUP)
    monkeypatch.setattr(md, "entry_points",
                        lambda group=None: [ep] if group == config.ENTRY_POINT_GROUP else [])
    sc = _scenario("controller.kind=plugin", "controller.entry=roll_pid")
    assert type(config.to_params(sc, jnp.float64).controller.plugin).__name__ == "RollPID"


@pytest.mark.parametrize(("entry", "match"), [
    ("plugin_laws:WrongShape", r"r_c must be a scalar"),
    ("plugin_laws:NotJittable", r"cannot be traced"),
])
def test_a_step_of_the_wrong_shape_or_not_jittable_is_refused_before_the_run(entry, match):
    sc = _scenario("controller.kind=plugin", f"controller.entry={entry}")
    with pytest.raises(config.ConfigError, match=rf"controller\.entry '{entry}'.*{match}"):
        config.to_params(sc, jnp.float64)


def test_a_dispersed_gain_the_plugin_lacks_and_gains_of_a_built_in_are_refused():
    data = _tiny_plugin()
    data["dispersions"] = [{"path": "controller.gains.k_z", "dist": "uniform", "low": 1.0,
                            "high": 2.0}]
    with pytest.raises(config.ConfigError, match=r"controller\.gains\.k_z.*no gain 'k_z'"):
        config.campaign_from_dict(data)
    with pytest.raises(config.ConfigError, match=r"controller\.gains is for kind: plugin"):
        _scenario("controller.gains={k_p: 1.0}")


def test_the_cli_exits_2_on_an_entry_that_does_not_import(tmp_path):
    camp = support.write_yaml(tmp_path / "c.yaml", {
        **_tiny_plugin(), "controller": {"kind": "plugin", "entry": "no_such_module_xyz:L"}})
    res = support.marv("run", str(camp), "--out", str(tmp_path / "out"), "--quiet", env=_env())
    assert res.returncode == 2
    assert "controller.entry" in res.stderr and "no_such_module_xyz" in res.stderr
    assert "Traceback" not in res.stderr


# --- the export cache knows the plug-in's code ---------------------------------------------------

_LAW = '''
import dataclasses
import jax.numpy as jnp
from marv_jax.numerics.tree import pytree_dataclass

SCALE = {scale}

@pytree_dataclass
class Gains:
    k_p: float = 2500.0

@dataclasses.dataclass(frozen=True)
class Law:
    n_states: int = 0
    Gains: type = Gains

    def init(self, gains, first):
        return ()

    def step(self, gains, law):
        return -SCALE * gains.k_p * (law.reading.roll_rad - law.ref.gamma), law.state
'''


def test_an_edited_plugin_is_another_exported_program(tmp_path, monkeypatch):
    """A plug-in's code is reached through a static field (an object), which the names from
    the kernel do not lead to: the key holds it (kernel.plugin_code_roots). The plug-in's
    module edited between two loads (as between two runs) gives another export key, where
    the package's own code hash alone would not see it."""
    monkeypatch.syspath_prepend(str(tmp_path))
    path = tmp_path / "edited_law_mod.py"
    data = support.tiny(samples=8, chunk_size=8)
    data["controller"] = {"kind": "plugin", "entry": "edited_law_mod:Law"}
    devices = kernel.select_devices(1)

    def key(scale):
        path.write_text(textwrap.dedent(_LAW.format(scale=scale)))
        if "edited_law_mod" in sys.modules:
            importlib.reload(sys.modules["edited_law_mod"])
        plant = Problem(config.campaign_from_dict(data))
        return (kernel.export_key(plant, kernel.LANES, devices),
                cache.code_hash(kernel.batched_run), kernel.traced_code_hash(plant))

    try:
        key_a, package_a, traced_a = key(1e-4)
        assert key(1e-4)[0] == key_a  # unedited: the same program
        key_b, package_b, traced_b = key(2e-4)  # SCALE edited
    finally:
        sys.modules.pop("edited_law_mod", None)
    assert key_b != key_a and traced_b != traced_a
    assert package_b == package_a  # what the key held before: blind to the plug-in


def test_the_code_hash_reaches_the_built_ins_through_the_registry(monkeypatch):
    """The built-in laws are instances in ``autopilot.BUILT_IN``: the code hash walks their
    classes, so a law function they call patched from outside (tlc.tlc_command_m) is another
    program, as it was when controller_command_m named it."""
    from marv_jax.model import tlc

    h = kernel.traced_code_hash()
    with monkeypatch.context() as m:
        m.setattr(tlc, "tlc_command_m", lambda *a, **k: 0.0)
        assert kernel.traced_code_hash() != h
    assert kernel.traced_code_hash() == h


_GRAD_RTOL = 1e-4  # jax.grad against central differences, h = 1e-4 in box units, float64
_H = 1e-4


@pytest.mark.slow
def test_dgsm_and_the_worst_case_differentiate_through_a_plugin_and_its_gain():
    """The gradient studies (``marv dgsm``, ``marv worst-case``: one smooth surrogate, one
    search in the sampler's coordinates) take a plug-in: ∂(peak mass offset)/∂u through the
    PID's step, with its gain k_p dispersed, is finite, not zero along k_p, and equals central
    differences of the same surrogate."""
    from marv_jax.studies import dgsm

    data = _tiny_plugin(samples=8, chunk_size=8)
    data["dispersions"] = [data["dispersions"][0],
                           {"path": "controller.gains.k_p", "dist": "uniform", "low": 1600.0,
                            "high": 3600.0}]
    c = config.campaign_from_dict(data)
    search = dgsm.dgsm_search(c, metric="peak_mass_offset_m")
    names = list(search.box.names)
    k = names.index("controller.gains.k_p")
    z0 = np.full(len(names), 0.5)
    e = np.zeros(len(names))
    e[k] = _H
    rows = np.stack([z0, z0 + e, z0 - e, z0])
    f, g = dgsm.surrogate_value_and_grad(search, rows, np.zeros((4, len(search.box.paths))))
    assert np.isfinite(f).all() and np.isfinite(g).all()
    fd = (f[1] - f[2]) / (2 * _H)
    assert g[0, k] != 0.0 and g[0, k] == pytest.approx(fd, rel=_GRAD_RTOL)


@pytest.mark.slow
def test_rare_and_converge_fly_a_plugin(tmp_path):
    """``marv rare``'s campaign adapter (coordinates → the kernel) and ``marv converge`` (the
    campaign at two steps) take a plug-in campaign: the adapter's row of a point is bitwise the
    kernel's for the same values, and the PID's rows at 1 and 0.5 ms agree within converge's
    default tolerances."""
    from marv_jax.engine import kernel as engine_kernel
    from marv_jax.studies import converge, rare

    data = _tiny_plugin(samples=8, chunk_size=8)
    data["dispersions"] = [data["dispersions"][0],
                           {"path": "controller.gains.k_p", "dist": "uniform", "low": 1600.0,
                            "high": 3600.0}]
    c = config.campaign_from_dict(data)
    prob = rare.CampaignProblem(c, "peak_mass_offset_m", batch=8, devices=1)
    u = np.random.default_rng(1).standard_normal((2, prob.dim))
    _, rows = prob(u, np.array([c.seed, 5]))
    values = {k: v[:1] for k, v in prob.values(u).items()}
    ref = engine_kernel.compute_rows_from_values(c, values, devices=1, chunk_size=8)
    assert "controller.gains.k_p" in values
    np.testing.assert_array_equal(ref["controller.gains.k_p"].to_numpy(),
                                  rows["controller.gains.k_p"].to_numpy()[:1])
    camp = support.write_yaml(tmp_path / "c.yaml", data)
    res = converge.run_converge(camp, [0.001, 0.0005], 4, devices=1)
    assert res["ok"], res


@pytest.mark.slow
def test_a_plugin_edited_between_two_runs_flies_its_new_code(tmp_path, monkeypatch):
    """Two runs of the same campaign file in one process (as a notebook runs them), the
    plug-in's module edited between them: the second flies the edited law (other rows), and
    the law edited back flies the first rows again, bit for bit (its program, not a stale
    one, in the process's kernels and the export cache)."""
    from marv_jax import api

    monkeypatch.syspath_prepend(str(tmp_path))
    path = tmp_path / "edited_run_mod.py"
    data = support.tiny(samples=8, chunk_size=8)
    data["controller"] = {"kind": "plugin", "entry": "edited_run_mod:Law"}
    camp = support.write_yaml(tmp_path / "c.yaml", data)

    def rows(scale):
        path.write_text(textwrap.dedent(_LAW.format(scale=scale)))
        if "edited_run_mod" in sys.modules:
            importlib.reload(sys.modules["edited_run_mod"])
        return api.rows(camp, devices=1)

    try:
        first, edited, back = rows(1e-4), rows(2e-4), rows(1e-4)
    finally:
        sys.modules.pop("edited_run_mod", None)
    assert not np.array_equal(first["peak_mass_offset_m"], edited["peak_mass_offset_m"])
    support.assert_rows_equal(first, back)
