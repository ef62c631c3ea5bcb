"""The gradient studies' programs (``worst_case.Search``: DGSM, worst case) through the
persistent cache (``engine.cache.exported_program``): a program stored by one study is loaded by
the next without a trace, gives the traced program's values and gradients bitwise, and — the
campaign's nominal values being arguments of the program, not constants in it — serves every
campaign of the same structure, with that campaign's values. FORM's surrogate
(``rare.CampaignSurrogate``, ``marv rare --method is``) goes through the same cache
(``cache.stored_program``), its noise key an argument too.

In process, on a tiny campaign (forward mode: the cheapest compile; FORM's is reverse mode),
with a cache folder of the test's own; the cache's state of this process is put back
afterwards.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from marv_jax.engine import cache
from marv_jax.scenario import config
from marv_jax.studies import worst_case

_EXACT = 0.0  # the same program on the same inputs: bitwise

TINY = {
    "name": "tiny_search",
    "seed": 3,
    "samples": 8,
    "chunk_size": 8,
    "initial": {"alt_m": 25000.0},
    "command": {"profile": "step", "final_deg": 3.0},
    "sim": {"duration_s": 0.05, "dt_s": 0.001},
    "dispersions": [
        {"path": "aero.cy_alpha", "dist": "relative", "pct": 30},
        {"path": "atmosphere.density_factor", "dist": "uniform", "low": 0.9, "high": 1.1},
    ],
}


def _search(alt_m: float = 25000.0, **kw):
    c = config.campaign_from_dict({**TINY, "initial": {"alt_m": alt_m}})
    return worst_case.Search(c, "peak_mass_offset_m", mode="forward", **kw)


def _u(search, n: int = 3):
    return np.random.default_rng(0).uniform(0.1, 0.9, (n, search.box.n_coords))


def _at(search, u):
    return search.value_and_grad(u, np.zeros((len(u), len(search.box.paths))))


def test_the_key_is_the_programs_structure_not_the_campaigns_values():
    """No compile: the key covers the batch, the derivative, the metric, τ and the static
    structure (the step count, the law), and not a nominal value (another entry altitude is
    the same program with another argument)."""
    a = _search()
    key = a.export_key(3)
    assert _search(26000.0).export_key(3) == key
    for other in ({"sim": {"duration_s": 0.06, "dt_s": 0.001}},
                  {"sim": {"duration_s": 0.05, "dt_s": 0.0005}},
                  {"controller": {"kind": "pd"}}):
        s = worst_case.Search(config.campaign_from_dict({**TINY, **other}), "peak_mass_offset_m",
                              mode="forward")
        assert s.export_key(3) != key, other
    assert a.export_key(4) != key
    assert _search(temperature=2e-4).export_key(3) != key
    c = config.campaign_from_dict(TINY)
    assert worst_case.Search(c, "peak_mass_offset_m", mode="central").export_key(3) != key
    assert worst_case.Search(c, "overshoot_pct", mode="forward").export_key(3) != key


@pytest.fixture(scope="module")
def searched(tmp_path_factory):
    """In a fresh cache folder: the tiny campaign traced without the export layer (the
    reference), then exported and stored (a miss), then loaded by a new Search (a hit); the
    campaign at another entry altitude traced without the layer, then loaded from the first
    campaign's stored program. Three traces of the forward-mode program are this file's time."""
    state = dict(cache._STATE)
    previous = jax.config.jax_compilation_cache_dir
    folder = tmp_path_factory.mktemp("search") / "cache"
    out = {"dir": folder}
    try:
        cache.configure(True, folder)
        with pytest.MonkeyPatch.context() as m:
            m.setattr(cache, "export_available", lambda: "switched off by the test")
            traced = _search()
            out["u"] = u = _u(traced)
            out["ref"] = _at(traced, u)
            other = _search(26000.0)
            out["other_ref"] = _at(other, u)
            out["traced_state"] = traced.compile_state
        stored = _search()
        out["stored"] = _at(stored, u), stored.compile_state
        loaded = _search()
        out["loaded"] = _at(loaded, u), loaded.compile_state
        other = _search(26000.0)
        out["other"] = _at(other, u), other.compile_state
        yield out
    finally:
        cache._STATE.update(state)
        jax.config.update("jax_compilation_cache_dir", previous)
        cache._reset()


def _max_diff(a, b) -> float:
    return max(float(np.max(np.abs(np.asarray(x) - np.asarray(y)), initial=0.0))
               for x, y in zip(a, b, strict=True))


@pytest.mark.slow
def test_a_stored_search_program_round_trips_bitwise(searched):
    """Traced (no export), exported and stored (a miss), loaded (a hit): the same surrogate
    values and gradients, bitwise; one entry in the folder."""
    assert searched["traced_state"] == "fallback: switched off by the test"
    (stored, s_state), (loaded, l_state) = searched["stored"], searched["loaded"]
    assert (s_state, l_state) == ("miss", "hit")
    assert len(list((searched["dir"] / cache.EXPORT_DIR).glob("*.bin"))) == 1
    f, g = searched["ref"]
    assert np.all(np.isfinite(f)) and np.any(g != 0)  # a real gradient, not zeros
    assert _max_diff(searched["ref"], stored) <= _EXACT
    assert _max_diff(searched["ref"], loaded) <= _EXACT


@pytest.mark.slow
def test_a_stored_program_serves_another_campaign_with_its_own_values(searched):
    """The entry altitude 26 km instead of 25 km: the stored program (a hit) gives what that
    campaign's own trace gives, bitwise — not the stored campaign's numbers."""
    other, state = searched["other"]
    assert state == "hit"
    assert _max_diff(searched["other_ref"], other) <= _EXACT
    assert _max_diff(searched["ref"], other) > 0  # the altitude is seen


# --- FORM's surrogate (rare.CampaignSurrogate): the same cache, the noise key an argument ---

# a roll step that moves the mass past its trim offset within the flight, below the servo's
# rate limit (so the peak mass offset is the flight's, not the trim's at t = 0, and moves with
# the dispersions), through turbulence (so the program takes a noise key)
TURBULENT = {**TINY, "name": "tiny_form", "command": {"profile": "step", "final_deg": -3.0},
             "sim": {"duration_s": 0.1, "dt_s": 0.001},
             "turbulence": {"intensity": "severe", "length_m": 533.4, "tick_s": 0.002}}


def _form(seed: int):
    from marv_jax.studies import rare

    prob = rare.CampaignProblem(config.campaign_from_dict(TURBULENT), "max_alpha_deg", batch=8,
                                devices=1)
    return rare.CampaignSurrogate(prob, seed, np.zeros(prob.dim)), prob


@pytest.mark.slow
def test_forms_surrogate_round_trips_and_serves_another_noise_seed(tmp_path):
    """FORM's program through the cache (``cache.stored_program``): stored (a miss), then
    loaded (a hit), the same value and gradient bitwise; the noise key being an argument, a
    surrogate at another noise seed loads the same entry and gets what its own trace (no
    export) gives, bitwise, not the first seed's. (That an exported program is the traced
    one is also pinned by test_rare's ``test_campaign_surrogate_matches_the_pinned``.) Two
    traces of the reverse-mode program are this test's time."""
    state = dict(cache._STATE)
    previous = jax.config.jax_compilation_cache_dir
    try:
        cache.configure(True, tmp_path / "cache")
        with pytest.MonkeyPatch.context() as m:
            m.setattr(cache, "export_available", lambda: "switched off by the test")
            traced, prob = _form(5)
            u = np.random.default_rng(1).standard_normal(prob.dim)
            other_ref = traced.value_and_grad(u)
            assert traced.compile_state == "fallback: switched off by the test"
        stored = _form(0)[0]
        assert stored.export_key() == _form(5)[0].export_key()  # the seed is an argument
        got = stored.value_and_grad(u)
        loaded = _form(0)[0]
        again = loaded.value_and_grad(u)
        other = _form(5)[0]
        other_got = other.value_and_grad(u)
        assert (stored.compile_state, loaded.compile_state, other.compile_state) == (
            "miss", "hit", "hit")
    finally:
        cache._STATE.update(state)
        jax.config.update("jax_compilation_cache_dir", previous)
        cache._reset()
    assert np.isfinite(got[0]) and np.all(np.abs(got[1]) > 1e-6)  # a real gradient
    assert _max_diff(got, again) <= _EXACT
    assert _max_diff(other_ref, other_got) <= _EXACT
    assert _max_diff(got, other_got) > 0  # the seed is seen
