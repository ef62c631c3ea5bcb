"""Baseline 2: NumPy, batch-vectorised RK4 — every state component a row of shape (N,).

The equations are ``benchmarks/_equations.py`` (the engine's model, written without JAX); this
module runs them on (N,)-arrays: one Python-level loop over the steps, each NumPy call working
on all samples at once. Parameters come from the engine's own ``Params`` (the same leaves the
engine is given), so the scenario is the same by construction.
"""

from __future__ import annotations

import numpy as np

from benchmarks import _equations as eq

# Params attribute paths in the order of eq._PARAMS.
_VEHICLE = ("mass_kg", "moving_mass_kg", "inertia_x_kgm2", "inertia_y_kgm2", "inertia_z_kgm2",
            "moving_mass_inertia_kgm2", "length_m", "ref_area_m2", "track_x_m")
_AERO = ("cx0", "cx_alpha2", "cx_beta2", "cy0", "cy_alpha", "cz0", "cz_beta", "mx0", "mx_beta",
         "mx_wx", "mx_wy", "my_beta", "my_wy", "mz0", "mz_alpha", "mz_wz")
PARAM_PATHS = (
    [("vehicle", a) for a in _VEHICLE] + [("aero", a) for a in _AERO]
    + [("atmosphere", "density_factor"), ("wind", "scale"), ("wind", "azimuth_rad")]
    + [("actuator", a) for a in ("omega_a", "zeta_a", "rate_max_mps", "r_max_m", "r_stop_m")]
    + [("initial", "roll_rad")]
    + [("mass_command", "y", a) for a in ("offset_m", "step_m", "step_time_s", "amplitude_m",
                                           "frequency_hz", "phase_rad")]
    + [("controller", a) for a in ("zeta", "omega_n", "omega_diff")]
    + [("command", a) for a in ("final_rad", "rate_radps", "shaping_omega", "shaping_zeta",
                                "trigger_q_pa")]
    + [("model", "vehicle", a) for a in _VEHICLE] + [("model", "aero", a) for a in _AERO]
    + [("model", "density_factor")]
)
assert len(PARAM_PATHS) == eq.NP
_INITIAL = ("alpha_offset_rad", "flight_path_rad", "heading_rad", "speed_mps", "x_m", "alt_m",
            "z_m", "wx_radps", "wy_radps", "wz_radps", "mass_y_m", "mass_z_m", "mass_vy_mps",
            "mass_vz_mps")


def _get(obj, attrs):
    for a in attrs:
        obj = getattr(obj, a)
    return obj


def check_supported(p) -> None:
    """The baselines implement the benchmark scenario's static switches only."""
    c, k, a, e = p.command, p.controller, p.actuator, p.env
    want = dict(profile=(c.profile, "ramp"), shaped=(c.shaped, True),
                trigger=(c.trigger, "dynamic_pressure"), kind=(k.kind, "tlc"),
                feedforward=(k.feedforward, True), reference=(k.reference, "differentiator"),
                bandwidth=(k.bandwidth, "constant"), ideal=(a.ideal, False),
                aerodynamics=(e.aerodynamics, True), gravity=(e.gravity, True),
                wind=(e.wind, True), unsteady_aero=(e.unsteady_aero, False),
                trim=(p.initial.trim, True))
    bad = {name: got for name, (got, expected) in want.items() if got != expected}
    if bad:
        raise ValueError(f"baseline equations do not cover these switches: {bad}")


def param_table(pb, n: int) -> np.ndarray:
    """(NP, n) float64 parameter rows from a (possibly batched) engine ``Params``."""
    check_supported(pb)
    rows = np.empty((eq.NP, n))
    for i, attrs in enumerate(PARAM_PATHS):
        rows[i] = np.broadcast_to(np.asarray(_get(pb, attrs), dtype=np.float64), (n,))
    return rows


def initial_conditions(pb) -> dict:
    return {name: float(np.asarray(getattr(pb.initial, name))) for name in _INITIAL}


def run(pb, n: int, n_steps: int | None = None, dt: float | None = None):
    """Simulate the ``n`` samples of ``pb`` → (x_final (NX, n), d_final (ND, n), metrics,
    status)."""
    rows = param_table(pb, n)
    n_steps = pb.n_steps if n_steps is None else n_steps
    dt = pb.dt_s if dt is None else dt
    # constant parameters as Python floats, dispersed ones as rows
    prm = [float(r[0]) if np.all(r == r[0]) else r.copy() for r in rows]
    x = eq.initial_state(rows, initial_conditions(pb))
    d = eq.initial_discrete(n)
    xs, k, acc = np.empty_like(x), np.empty_like(x), np.empty_like(x)
    sig, sig_stage = np.empty((eq.NS, n)), np.empty((eq.NS, n))
    t_end = n_steps * dt
    t_ss = (1.0 - eq.STEADY_STATE_FRACTION) * t_end
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for i in range(n_steps):
            t = float(i) * dt
            eq.rk4_step(x, t, dt, prm, d, xs, k, acc, sig, sig_stage)
            eq.post(x, acc, sig, d, t, dt, prm, t_ss)
        eq.rhs(x, t_end, prm, d, k, sig)
        eq.update_running(d, sig, t_end, prm, t_ss)
    metrics, status = eq.finalize(d, rows, dt, t_end)
    return x, d, metrics, status
