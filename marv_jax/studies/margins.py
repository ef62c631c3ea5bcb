"""Linear stability margins of the roll loop, from the 6-DOF model itself (docs/model.md §6, §7a).

At a flight condition of a scenario — a time ``at_time`` on the scenario's own simulated
trajectory, or the first time its dynamic pressure reaches ``at_q`` — the whole closed-loop
model (two-body dynamics, aerodynamics, servo, sensor lags, the roll law) is linearised with
``jax.jacfwd`` about the state x(T) that the trajectory reached, and the loop is broken

  (a) ``break_at="command"``: at the mass command r_c. Input u = the r_c that the servo
      reads, output v = the law's r_c;
  (b) ``break_at="measurement"``: at the roll measurement γ. Input w = the roll the law reads
      (every use of the measured roll inside the law: the error e₁, the Euler-rate γ̇ and the
      attitude matrix of α, β), output v = the measured roll; the rate gyros' path stays
      closed.

With ẋ = F(x, w), v = H(x) linearised (A = ∂F/∂x, B = ∂F/∂w, C = ∂H/∂x; no feedthrough) the
loop transfer in the negative-feedback convention is

    L(s) = −C (sI − A)⁻¹ B · e^{−sτ}

(for (a) C = K = ∂law/∂x), τ an optional extra pure delay (``extra_delay_s``: the linear
prediction of a flight computer: a zero-order hold adds ≈ T_c/2, a frame of computation T_c,
docs/model.md §7a). Closing the loop (w = v) gives the frozen-time closed loop A + B C; both
breaks have the same closed-loop poles (tested).

**Frozen-time linearisation.** The trajectory is not an equilibrium: ẋ(T) ≠ 0 (the vehicle
descends, decelerates and pitches). A, B, C are the Jacobians at (x(T), T) with time and the
controller's reference held fixed: the reference-filter states (prefilter, pseudo-
differentiators) and the reference (γ̄, γ̄̇, γ̄̈) are outside the loop (they are driven by the
command only), so they are **dropped** from the state (with the reference held their rows of
A are 0 and they enter neither B nor C; the simulator's closed-loop Jacobian restricted to the
kept states equals A + B C: tested). The disturbance observer's states (``tlc_dob``) are in
the loop and kept; so are the sensors' lag states, the turbulence filters and the gust
distance (their inputs are frozen: noise is exogenous). The result is the loop a 'frozen'
vehicle would have for perturbations much faster than the trajectory changes: meaningful for
ω ≫ 1/(the time over which the condition changes); the loop crosses over near 85 rad/s while
q doubles in ≈ 4 s.

**Crossings.** The full loop has lightly damped body (weathercock/coning) modes (ζ ≈ 0.003 to
0.007 on the paper's case at 50–200 kPa; less with less aerodynamic damping) and slow
trajectory modes (|s| < 0.1 1/s, some unstable with the loop open), so |L| and ∠L can cross
their critical values many times. L(jω) is evaluated on a dense log grid (``w_min``…``w_max``,
default 10⁻²…10⁴ rad/s, 400 points a decade) plus points clustered about the imaginary part of
every pole and transmission zero of the loop inside that range (at ±0.01…1000 × their real
parts), plus a linear grid resolving e^{−jωτ}; every sign change of |L| − 1 (gain crossovers)
and of Im L with Re L < 0 (phase crossovers) is refined by ``scipy.optimize.brentq``. Then (PM and
GM picked as python-control picks them):

* PM_i = (∠L(jω_i) mod 360°) − 180° at each gain crossover ω_i: |PM_i| is how far from −1 the
  curve crosses the unit circle, the sign on which side. The reported PM is the one of least
  |PM_i| (its crossover ω_gc is reported with it): the minimum over the crossings. A narrow
  resonance poking through |L| = 1 far from −1 gives a crossing of large |PM_i| whatever its
  sign (e.g. −147° near the 10 rad/s lateral mode at ω_n = 10), which this rule passes over;
* GM_i = 1/|L(jω_p)| at each phase crossover; the reported GM is the one of least |log GM_i|
  (in dB; negative = the loop goes unstable if the gain is *reduced* by that much).
  ``gm_upper_db`` / ``gm_lower_db`` are the smallest increase / reduction separately;
* DM = min_i (PM_i mod 360°)/ω_i, the smallest extra delay that puts a crossover on −1;
* SM = min_ω |1 + L(jω)|, the stability (disk) margin;
* ``closed_loop_unstable``: the closed loop's poles with real part > ``_UNSTABLE_TOL``, the
  extra delay included (its Padé approximant): the margins above are those of a stable loop
  only when it is 0 (e.g. with τ > DM, PM(τ) < 0 and this counts the unstable pair).

Crossings below ``w_min`` are not searched: the frozen-time model has no meaning there (the
trajectory modes have periods longer than the flight). Above it every crossing counts; e.g. at
400 kPa on the paper's case a trajectory mode makes a phase crossover at 0.18 rad/s with
|L| = +85 dB: a gain-*reduction* margin (``gm_lower_db``) that the least-|log GM| rule passes
over for the +13.4 dB one at 284 rad/s. ``open_loop_unstable`` counts the unstable poles of A
(slow trajectory modes, with the loop open), which a Nyquist count would need; the closed-loop
count above is computed directly instead.

Command line (the lead wires it as ``marv margins``)::

    marv margins SCENARIO.yaml [--at-time T | --at-q Q] [--delay S]
                                             [--out FILE] [--set K=V ...]
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.signal
from jax.flatten_util import ravel_pytree

from marv_jax.model import actuator as act
from marv_jax.model import atmosphere, columns, dynamics, simulate, tlc
from marv_jax.model import flight_computer as fcomp
from marv_jax.model.command import raw_command_rad
from marv_jax.model.kinematics import dcm_ground_to_body
from marv_jax.model.tlc import Reference
from marv_jax.model.types import ControllerKind, Params
from marv_jax.numerics.integrate import integrate
from marv_jax.scenario import config

BREAKS = ("command", "measurement")
W_MIN = 1e-2  # rad/s: the grid's low end (frozen-time cutoff, see the module docstring)
W_MAX = 1e4  # rad/s
POINTS_PER_DECADE = 400
_UNSTABLE_TOL = 1e-6  # 1/s: a pole counts as unstable above this real part
PADE_ORDER = 10  # the delay's Padé approximant in the closed-loop stability check
METHOD = ("frozen-time jacfwd linearisation of the 6-DOF closed loop about x(T) of the "
          "scenario's own trajectory (reference filters and reference held fixed, dropped); "
          "L(s) = -C (sI - A)^-1 B e^(-s tau); all crossings on a dense log grid "
          f"{W_MIN:g}..{W_MAX:g} rad/s ({POINTS_PER_DECADE}/decade, clustered at the loop's "
          "poles and zeros) refined by brentq; PM, GM as python-control (least |PM|, least "
          "|log GM| over crossings), DM = min_i PM_i/w_i, SM = min |1 + L|")


# --- the trajectory -----------------------------------------------------------------------------

@dataclasses.dataclass
class Trajectory:
    """The scenario's own closed-loop run, every step saved: states, the signals and the discrete
    carry held over each step (host arrays; index i is t = i·dt)."""

    p: Params
    t_s: np.ndarray
    states: Any
    signals: dict
    carry: Any
    status: int


def _field_with_carry(p, x, t, d):
    """simulate.vector_field that also returns the carry it was called with (for the history)."""
    dx, sig = simulate.vector_field(p, x, t, d)
    return dx, (sig, dataclasses.replace(d, running=None))  # the metrics are not needed


def _post_with_carry(p, x, x_next, out, d, t):
    return simulate.post_step(p, x, x_next, out[0], d, t)


@jax.jit
def _fly(p: Params):
    x0, d0 = simulate.start(p)  # p: drawn by fly
    _, d_f, _, history = integrate(_field_with_carry, _post_with_carry, p, x0, d0, dt=p.dt_s,
                                   n_steps=p.n_steps, save_every=1,
                                   stage_unroll=simulate.STAGE_UNROLL, pre=simulate.pre_step)
    states, (signals, carry) = history
    return states, signals, carry, d_f.status


def fly(p: Params) -> Trajectory:
    """Simulate ``p`` (float64) and keep every step (what the margins are computed about). The
    kept ``p`` holds its sample's drawn layered profiles (simulate.with_draws), which the
    linearised vector field reads too."""
    p = simulate.with_draws(p)
    states, signals, carry, status = jax.device_get(_fly(p))
    return Trajectory(p=p, t_s=np.arange(p.n_steps + 1) * p.dt_s, states=states,
                      signals=signals, carry=carry, status=int(status))


def _as_trajectory(src) -> Trajectory:
    if isinstance(src, Trajectory):
        return src
    if isinstance(src, Params):
        return fly(src)
    return fly(config.to_params(src))  # a validated Scenario


def condition_index(tr: Trajectory, at_time=None, at_q=None) -> int:
    """The step index of the flight condition: the step nearest ``at_time`` or the first step
    whose dynamic pressure is ≥ ``at_q``. ConfigError if neither/both is given or it is not
    on the trajectory."""
    if (at_time is None) == (at_q is None):
        raise config.ConfigError("margins: give exactly one of at_time (--at-time) and at_q "
                                 "(--at-q)")
    t_end = tr.t_s[-1]
    if at_time is not None:
        if not (0.0 <= at_time <= t_end + 0.5 * tr.p.dt_s):
            raise config.ConfigError(f"margins: --at-time {at_time:g} s is outside the flight "
                                     f"0 … {t_end:g} s")
        i = int(round(at_time / tr.p.dt_s))
    else:
        q = tr.signals["q_pa"]
        hit = np.nonzero(q >= at_q)[0]
        if hit.size == 0:
            raise config.ConfigError(f"margins: --at-q {at_q:g} Pa: the dynamic pressure never "
                                     f"reaches it (max {q.max():.6g} Pa in {t_end:g} s"
                                     f"{_status_note(tr)})")
        i = int(hit[0])
    if not bool(tr.carry.alive[i]):
        raise config.ConfigError(f"margins: t = {tr.t_s[i]:g} s: the run has failed before it"
                                 f"{_status_note(tr)}; no flight condition there")
    return i


def _status_note(tr: Trajectory) -> str:
    if tr.status == columns.STATUS["ok"]:
        return ""
    i = np.nonzero(tr.carry.status != columns.STATUS["ok"])[0]
    when = f" at t = {tr.t_s[i[0]]:g} s" if i.size else ""
    return f"; the run's status is {columns.STATUS_NAMES[tr.status]}{when}"


def _at(tree, i):
    return jax.tree_util.tree_map(lambda a: a[i], tree)


def reference_at(p: Params, x, d, t_s) -> Reference:
    """The controller's reference (γ̄, γ̄̇, γ̄̈) at (x, t): the flight computer's held one, or
    the continuous filters' output for the current raw command."""
    if p.env.sampled:
        return Reference(*d.fc.ref)
    u = raw_command_rad(p.command, t_s, d.t_cmd_s, simulate.held_roll_rad(p, d))
    return simulate.current_reference(p, x, d, t_s, u)[0]


# --- the loop, linearised -----------------------------------------------------------------------

def _measure(p: Params, x):
    noise = jnp.zeros(10, x.vel_g_mps.dtype) if p.env.sensors else None  # noise is exogenous
    return simulate.measurement(p, x, noise)


def _law(p: Params, x, ref, t_s, roll_read=None):
    """(r_c, observer rates) of the roll law at x; ``roll_read`` replaces the measured roll."""
    m = _measure(p, x)
    if roll_read is not None:
        m = m._replace(euler_rad=m.euler_rad.at[2].set(roll_read))
    r_cmd, obs = simulate.controller_command_m(p, x, m, ref, t_s)
    return r_cmd[1], obs


def _plant(p_open: Params, d, x, u, ref, t_s):
    """dx/dt with the servo reading r_c = ``u``: the sampled branch of vector_field, which runs
    no law (the reference-filter and observer rates are 0 there)."""
    L = p_open.env.delay_steps
    dt = x.vel_g_mps.dtype
    fc = fcomp.Carry(outputs_m=jnp.full((L + 1,), u, dt), applied_m=u,
                     ref=jnp.stack(ref).astype(dt), phi=jnp.zeros((4, 4), dt),
                     gamma=jnp.zeros(4, dt), c_out=jnp.zeros((3, 4), dt), d_out=jnp.zeros(3, dt))
    return simulate.vector_field(p_open, x, t_s, dataclasses.replace(d, fc=fc))[0]


def _kept_indices(x0) -> np.ndarray:
    """Indices of the flat state (ravel_pytree order) without the reference-filter states
    ctrl[0:4] (static: from the shapes)."""
    mark = jax.tree_util.tree_map(lambda a: np.zeros(np.shape(a)), x0)
    mark.ctrl[:4] = 1.0
    return np.nonzero(np.concatenate([np.ravel(a) for a in
                                      jax.tree_util.tree_leaves(mark)]) == 0.0)[0]


def state_labels(x0) -> list[str]:
    """Names of the kept flat state's entries, e.g. ``euler_rad[2]``, ``mass_pos_m[1]``."""
    out = []
    for path, leaf in jax.tree_util.tree_flatten_with_path(x0)[0]:
        name = "".join(str(k) for k in path).lstrip(".")
        out.extend(f"{name}[{j}]" for j in range(int(np.size(leaf))))
    return [out[j] for j in _kept_indices(x0)]


def _observer_indices(x0) -> np.ndarray:
    """Positions of the observer states ctrl[4:] (tlc_dob) in the kept flat state."""
    mark = jax.tree_util.tree_map(lambda a: np.zeros(np.shape(a)), x0)
    mark.ctrl[4:] = 1.0
    flat = np.concatenate([np.ravel(a) for a in jax.tree_util.tree_leaves(mark)])
    return np.nonzero(flat[_kept_indices(x0)] == 1.0)[0]


@jax.jit
def _jacobians(p: Params, x0, d0, ref, t_s):
    """The pieces of both broken loops at (x0, t), on the kept flat state z (module docstring):

    A_p = ∂f/∂z, B_p = ∂f/∂u of the plant with the servo reading u;
    K_x = ∂r_c/∂z and O_x = ∂(observer rates)/∂z with the law's roll reading w held;
    K_w = ∂r_c/∂w, O_w = ∂(observer rates)/∂w; C_g = ∂(measured roll)/∂z;
    and the law's r_c at x0 with the servo's limit flags there."""
    p_open = dataclasses.replace(p, env=dataclasses.replace(p.env, sampled=True))
    z0, unravel = ravel_pytree(x0)
    idx = _kept_indices(x0)

    def full(zk):
        return unravel(z0.at[idx].set(zk))

    zk0 = z0[idx]
    w0 = _measure(p, x0).euler_rad[2]
    r_c0 = _law(p, x0, ref, t_s)[0]
    A_p, B_p = jax.jacfwd(lambda zk, u: ravel_pytree(_plant(p_open, d0, full(zk), u, ref,
                                                            t_s))[0][idx],
                          argnums=(0, 1))(zk0, r_c0)
    (K_x, K_w), (O_x, O_w) = jax.jacfwd(lambda zk, w: _law(p, full(zk), ref, t_s, w),
                                        argnums=(0, 1))(zk0, w0)
    C_g = jax.jacfwd(lambda zk: _measure(p, full(zk)).euler_rad[2])(zk0)
    a = p.actuator
    limits = {"at_position_limit": act.at_position_limit(a, r_c0),
              "at_rate_limit": act.at_rate_limit(a, r_c0, x0.mass_pos_m[1])}
    return {"A_p": A_p, "B_p": B_p, "K_x": K_x, "K_w": K_w, "O_x": O_x, "O_w": O_w,
            "C_g": C_g}, r_c0, limits


def assemble_loop(J: dict, obs_idx, break_at: str):
    """(A, B, C) of the loop broken at ``break_at`` from :func:`_jacobians`' pieces (numpy).

    (a) "command": ẋ = A_p x + B_p u + E(O_x + O_w C_g) x, v = (K_x + K_w C_g) x;
    (b) "measurement": ẋ = (A_p + B_p K_x + E O_x) x + (B_p K_w + E O_w) w, v = C_g x;
    E puts the observer's rates into their rows. Both close (w = v) to the same A_cl."""
    A_p, B_p, K_x, K_w = (np.asarray(J[k], float) for k in ("A_p", "B_p", "K_x", "K_w"))
    C_g = np.asarray(J["C_g"], float)
    E = np.zeros((A_p.shape[0], len(obs_idx)))
    E[obs_idx, np.arange(len(obs_idx))] = 1.0
    O_x = np.asarray(J["O_x"], float).reshape(len(obs_idx), A_p.shape[0])
    O_w = np.asarray(J["O_w"], float).reshape(len(obs_idx))
    if break_at == "command":
        return A_p + E @ (O_x + np.outer(O_w, C_g)), B_p, K_x + K_w * C_g
    return A_p + np.outer(B_p, K_x) + E @ O_x, B_p * K_w + E @ O_w, C_g


@jax.jit
def _condition(p: Params, x, ref, t_s):
    """The controller's view of the flight condition: g_f, a₁, a₂, λ₁, λ₂ (tlc.py)."""
    m = _measure(p, x)
    air = atmosphere.us76(m.alt_m)
    rho_std = air[0]
    C_gb = dcm_ground_to_body(m.euler_rad)
    P = dynamics.mass_position_body(p.model.vehicle, x.mass_pos_m)
    P_dot = dynamics.lift_to_3(x.mass_vel_mps)
    coupling, g_f = tlc.nominal_roll_model(p.model, m.euler_rad, m.omega_radps, C_gb @ m.vel_g_mps,
                                           rho_std, P, P_dot, sound_mps=air[3])
    a1, a2 = tlc.roll_coupling_jacobian(coupling, ref.gamma, ref.gamma_dot)
    spectrum = simulate.scheduled_spectrum(p, m, t_s, rho_std)
    lam1, lam2 = tlc.pd_spectrum(p.controller, t_s) if spectrum is None else spectrum
    return {"g_f": g_f, "a1": a1, "a2": a2, "lambda1": lam1, "lambda2": lam2}


# --- frequency response, crossings and margins --------------------------------------------------

def _hessenberg(A, B, C):
    """(H, QᵀB, CQ) with A = Q H Qᵀ: the same L, and a well-conditioned basis."""
    H, Q = scipy.linalg.hessenberg(A, calc_q=True)
    return H, Q.T @ B, C @ Q


def frequency_response(A, B, C, w, delay_s=0.0, D=0.0):
    """L(jω) = −(C (jωI − A)⁻¹ B + D) e^{−jωτ} at the frequencies ``w`` (rad/s)."""
    A, B, C = (np.asarray(v, float) for v in (A, B, C))
    w = np.atleast_1d(np.asarray(w, float))
    n = A.shape[0]
    M = 1j * w[:, None, None] * np.eye(n) - A[None]
    x = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (w.size, n))[..., None])[..., 0]
    return -(x @ C + D) * np.exp(-1j * w * delay_s)


def transmission_zeros(A, B, C, D=0.0):
    """Finite zeros of the SISO system (A, B, C, D): the generalised eigenvalues of the
    Rosenbrock pencil."""
    n = A.shape[0]
    M = np.block([[A, B[:, None]], [C[None, :], np.array([[D]])]])
    N = np.zeros((n + 1, n + 1))
    N[:n, :n] = np.eye(n)
    z = scipy.linalg.eigvals(M, N)
    return z[np.isfinite(z) & (np.abs(z) < 1e12)]


def _grid(A, B, C, delay_s, w_min, w_max):
    w = [np.logspace(math.log10(w_min), math.log10(w_max),
                     int(POINTS_PER_DECADE * math.log10(w_max / w_min)) + 1)]
    offsets = np.concatenate([-np.geomspace(1e-2, 1e3, 41)[::-1], [0.0], np.geomspace(1e-2, 1e3,
                                                                                       41)])
    for lam in np.concatenate([np.linalg.eigvals(A), transmission_zeros(A, B, C)]):
        wd = abs(lam.imag)
        if w_min < wd < w_max:
            half = max(abs(lam.real), 1e-9 * wd)
            w.append(wd + half * offsets)
    if delay_s > 0:
        w.append(np.arange(w_min, w_max, (2 * np.pi / delay_s) / 32))
    w = np.unique(np.concatenate(w))
    return w[(w >= w_min) & (w <= w_max)]


def _roots(fun, w, values):
    s = np.sign(values)
    out = []
    for i in np.nonzero(s[:-1] * s[1:] < 0)[0]:
        out.append(scipy.optimize.brentq(fun, w[i], w[i + 1], xtol=1e-13, rtol=1e-14,
                                         maxiter=200))
    out.extend(w[s == 0])
    return np.sort(np.asarray(out, float))


def margins_of_loop(A, B, C, *, delay_s: float = 0.0, D: float = 0.0, w_min: float = W_MIN,
                    w_max: float = W_MAX) -> dict:
    """Margins of L(s) = −(C (sI − A)⁻¹ B + D) e^{−sτ}, every crossing in [w_min, w_max]
    (see the module docstring). Degrees, dB, rad/s, s."""
    A, B, C = _hessenberg(np.asarray(A, float), np.asarray(B, float), np.asarray(C, float))
    Lf = functools.partial(frequency_response, A, B, C, delay_s=delay_s, D=D)
    w = _grid(A, B, C, delay_s, w_min, w_max)
    Lw = Lf(w)

    def log_mag(x):
        return float(np.log(np.abs(Lf(x)[0])))

    def imag(x):
        return float(Lf(x)[0].imag)

    w_gc = _roots(log_mag, w, np.log(np.abs(Lw)))
    w_pc = _roots(imag, w, Lw.imag)
    L_pc = Lf(w_pc) if w_pc.size else np.zeros(0, complex)
    w_pc = w_pc[L_pc.real < 0] if w_pc.size else w_pc
    L_pc = L_pc[L_pc.real < 0] if L_pc.size else L_pc
    L_gc = Lf(w_gc) if w_gc.size else np.zeros(0, complex)
    pm_i = np.remainder(np.angle(L_gc, deg=True), 360.0) - 180.0
    with np.errstate(divide="ignore"):
        gm_i_db = -20.0 * np.log10(np.abs(L_pc))
    dm_i = np.deg2rad(np.remainder(pm_i, 360.0)) / w_gc if w_gc.size else np.zeros(0)
    out = {"gm_db": math.inf, "w_pc_radps": math.nan, "gm_upper_db": math.inf,
           "gm_lower_db": -math.inf, "pm_deg": math.inf, "w_gc_radps": math.nan,
           "dm_s": math.inf, "w_dm_radps": math.nan}
    if gm_i_db.size:
        k = int(np.argmin(np.abs(gm_i_db)))
        out.update(gm_db=float(gm_i_db[k]), w_pc_radps=float(w_pc[k]))
        up, low = gm_i_db[gm_i_db >= 0], gm_i_db[gm_i_db < 0]
        out["gm_upper_db"] = float(up.min()) if up.size else math.inf
        out["gm_lower_db"] = float(low.max()) if low.size else -math.inf
    if pm_i.size:
        k = int(np.argmin(np.abs(pm_i)))
        j = int(np.argmin(dm_i))
        out.update(pm_deg=float(pm_i[k]), w_gc_radps=float(w_gc[k]), dm_s=float(dm_i[j]),
                   w_dm_radps=float(w_gc[j]))
    i = int(np.argmin(np.abs(1.0 + Lw)))
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
    res = scipy.optimize.minimize_scalar(lambda x: float(np.abs(1.0 + Lf(x)[0])),
                                         bounds=(lo, hi), method="bounded",
                                         options={"xatol": 1e-10 * hi})
    out["sm"] = float(min(res.fun, np.abs(1.0 + Lw[i])))
    out["crossings"] = {"gain_crossover_radps": w_gc.tolist(), "pm_deg": pm_i.tolist(),
                        "dm_s": dm_i.tolist(), "phase_crossover_radps": w_pc.tolist(),
                        "gm_db": gm_i_db.tolist()}
    poles = closed_loop_poles(A, B, C, delay_s=delay_s, D=D)
    out["closed_loop_unstable"] = int(np.sum(poles.real > _UNSTABLE_TOL))
    out["closed_loop_max_real"] = float(poles.real.max())
    return out


def pade_ss(delay_s: float, order: int = PADE_ORDER):
    """A state-space (A, B, C, D) of the (order, order) Padé approximant of e^{−sτ}, built in
    sτ and scaled (A/τ, B/τ): well conditioned for any τ > 0."""
    n = order
    c = np.array([math.factorial(2 * n - k) * math.factorial(n)
                  / (math.factorial(2 * n) * math.factorial(k) * math.factorial(n - k))
                  for k in range(n + 1)])
    num = (c * (-1.0) ** np.arange(n + 1))[::-1]  # descending powers of sτ
    den = c[::-1]
    A, B, C, D = scipy.signal.tf2ss(num, den)
    return A / delay_s, B[:, 0] / delay_s, C[0], float(D[0, 0])


def closed_loop_poles(A, B, C, *, delay_s: float = 0.0, D: float = 0.0) -> np.ndarray:
    """Poles of the loop closed (w = v) with an extra delay τ: exact for τ = 0 (the eigenvalues
    of A + B C); for τ > 0 the delay is its ``PADE_ORDER`` Padé approximant (accurate where
    ωτ ≲ 2·order, far above the crossovers). Loops without feedthrough only (the model's)."""
    A, B, C = (np.asarray(v, float) for v in (A, B, C))
    if D != 0.0:  # feedthrough: v = Cx + D' w with L = −(C(sI−A)⁻¹B + D), so D' = −D
        raise NotImplementedError("closed_loop_poles: loops with feedthrough")
    if delay_s <= 0.0:
        return np.linalg.eigvals(A + np.outer(B, C))
    Ad, Bd, Cd, Dd = pade_ss(delay_s)
    top = np.hstack([A + Dd * np.outer(B, C), np.outer(B, Cd)])
    bottom = np.hstack([np.outer(Bd, C), Ad])
    return np.linalg.eigvals(np.vstack([top, bottom]))


# --- the public API -----------------------------------------------------------------------------

@dataclasses.dataclass
class Loop:
    """One broken loop at one flight condition: state-space (A, B, C) and where it came from."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    break_at: str
    index: int
    t_s: float
    r_c_m: float
    limits: dict
    labels: list


def linear_loop(src, *, at_time=None, at_q=None, break_at: str = "command",
                index: int | None = None) -> Loop:
    """The loop broken at ``break_at`` at a flight condition of ``src`` (Scenario, Params or
    :class:`Trajectory`)."""
    if break_at not in BREAKS:
        raise config.ConfigError(f"margins: break_at must be one of {BREAKS}, not {break_at!r}")
    kind = (src.p if isinstance(src, Trajectory) else src).controller.kind
    if kind == ControllerKind.OPEN_LOOP:
        raise config.ConfigError("margins: controller.kind is open_loop: there is no loop")
    tr = _as_trajectory(src)
    p = tr.p
    i = condition_index(tr, at_time, at_q) if index is None else index
    x, d, t = _at(tr.states, i), _at(tr.carry, i), jnp.asarray(tr.t_s[i])
    ref = reference_at(p, x, d, t)
    J, r_c0, limits = jax.device_get(_jacobians(p, x, d, ref, t))
    A, B, C = assemble_loop(J, _observer_indices(x), break_at)
    return Loop(A, B, C, break_at, i, float(tr.t_s[i]), float(r_c0),
                {k: bool(v) for k, v in limits.items()}, state_labels(x))


def flight_condition(tr: Trajectory, i: int) -> dict:
    """(t, h, V, q, α, β, g_f, a₁, a₂, λ₁, λ₂, r) at step ``i`` of the trajectory."""
    s = {k: float(v[i]) for k, v in tr.signals.items()}
    x, d, t = _at(tr.states, i), _at(tr.carry, i), jnp.asarray(tr.t_s[i])
    c = {k: float(v) for k, v in
         jax.device_get(_condition(tr.p, x, reference_at(tr.p, x, d, t), t)).items()}
    return {"t_s": float(tr.t_s[i]), "alt_m": s["alt_m"], "speed_mps": s["speed_mps"],
            "mach": s["mach"], "q_pa": s["q_pa"], "alpha_deg": math.degrees(s["alpha_rad"]),
            "beta_deg": math.degrees(s["beta_rad"]), "mass_z_m": s["mass_z_m"],
            "mass_vz_mps": s["mass_vz_mps"], "roll_rate_radps": s["roll_rate_radps"], **c,
            "omega_n_radps": math.sqrt(max(c["lambda1"], 0.0))}


def _poles(loop: Loop) -> dict:
    """The open loop's unstable-pole count and the frozen closed loop's poles (no delay)."""
    ol = np.linalg.eigvals(loop.A)
    cl = closed_loop_poles(loop.A, loop.B, loop.C)
    return {"open_loop_unstable": int(np.sum(ol.real > _UNSTABLE_TOL)),
            "closed_loop_poles": sorted(([float(z.real), float(z.imag)] for z in cl
                                         if z.imag >= 0), key=lambda z: -z[0])}


def loop_margins(src, *, at_time=None, at_q=None, extra_delay_s: float = 0.0,
                 break_at: str = "command", index: int | None = None) -> dict:
    """GM, PM, ω_gc and DM of the roll loop broken at ``break_at`` ("command": the mass command
    r_c; "measurement": the roll measurement γ) at a flight condition (``at_time`` s on the
    trajectory, or the first time q ≥ ``at_q`` Pa) of ``src`` (Scenario, Params or a
    :class:`Trajectory` from :func:`fly`, which saves the re-run), with an optional extra pure
    delay. Keys: gm_db, w_pc_radps, gm_upper_db, gm_lower_db, pm_deg, w_gc_radps, dm_s,
    w_dm_radps, sm, crossings, the pole counts, t_s, r_c_m, limits, state_size."""
    if not extra_delay_s >= 0.0:
        raise config.ConfigError(f"margins: the extra delay must be ≥ 0 s, not {extra_delay_s}")
    loop = linear_loop(src, at_time=at_time, at_q=at_q, break_at=break_at, index=index)
    out = margins_of_loop(loop.A, loop.B, loop.C, delay_s=extra_delay_s)
    out.update(_poles(loop))
    out.update(break_at=break_at, extra_delay_s=float(extra_delay_s), t_s=loop.t_s,
               r_c_m=loop.r_c_m, limits=loop.limits, state_size=int(loop.A.shape[0]))
    return out


def _report(tr: Trajectory, i: int, extra_delay_s: float) -> dict:
    t0 = time.perf_counter()
    breaks = {b: loop_margins(tr, index=i, extra_delay_s=extra_delay_s, break_at=b)
              for b in BREAKS}
    return {"condition": flight_condition(tr, i), "extra_delay_s": float(extra_delay_s),
            "flight_computer_delay_s": flight_computer_delay_s(tr.p), "breaks": breaks,
            "method": METHOD, "linearisation_s": time.perf_counter() - t0}


def flight_computer_delay_s(p: Params) -> float:
    """The delay a sampled flight computer adds in the linear prediction: T_c/2 of the
    zero-order hold plus its transport delay τ_d (docs/model.md §7a); 0 for the continuous law.
    The margins linearise the continuous law: pass this as ``extra_delay_s`` to include it."""
    k = p.controller
    rate = float(k.rate_hz)
    return 0.5 / rate + float(k.delay_s) if rate > 0 else 0.0


def margins_report(scenario_path, at_time=None, at_q=None, overrides=(),
                   extra_delay_s: float = 0.0) -> dict:
    """Both breaks at one flight condition of a scenario file: {scenario, condition (t, h, V,
    q, α, β, g_f, a₁, a₂, λ₁, λ₂, …), breaks: {command, measurement}, method, timings}."""
    t0 = time.perf_counter()
    sc = config.load_scenario(scenario_path, list(overrides))
    tr = fly(config.to_params(sc))
    t_fly = time.perf_counter() - t0
    i = condition_index(tr, at_time, at_q)
    rep = _report(tr, i, extra_delay_s)
    return {"scenario": str(scenario_path), "name": sc.name, "overrides": list(overrides),
            "status": tr.status, **rep, "trajectory_s": t_fly}


def margins_along(src, times, extra_delay_s: float = 0.0) -> list[dict]:
    """Rows of (flight condition, margins of both breaks) at each time of ``times`` on one
    trajectory of ``src`` (Scenario, Params or Trajectory). Flat dicts, for a table."""
    tr = _as_trajectory(src)
    rows = []
    for t in times:
        i = condition_index(tr, at_time=float(t))
        c = flight_condition(tr, i)
        row = {k: c[k] for k in ("t_s", "alt_m", "speed_mps", "q_pa", "alpha_deg", "g_f",
                                 "a1", "a2", "mass_z_m", "mass_vz_mps", "roll_rate_radps")}
        for b in BREAKS:
            m = loop_margins(tr, index=i, extra_delay_s=extra_delay_s, break_at=b)
            for k in ("gm_db", "pm_deg", "w_gc_radps", "dm_s", "sm", "closed_loop_unstable"):
                row[f"{b}_{k}"] = m[k]
        rows.append(row)
    return rows


# --- command line -------------------------------------------------------------------------------

def format_report(rep: dict) -> str:
    c = rep["condition"]
    lines = [f"{rep['name']}: t = {c['t_s']:.3f} s, h = {c['alt_m'] / 1e3:.2f} km, "
             f"V = {c['speed_mps']:.0f} m/s, q = {c['q_pa'] / 1e3:.1f} kPa, "
             f"alpha = {c['alpha_deg']:.2f} deg, g_f = {c['g_f']:.4g} rad/s^2/m, "
             f"a1 = {c['a1']:.3g}, a2 = {c['a2']:.3g}, omega_n = {c['omega_n_radps']:.4g} rad/s",
             f"extra delay {1e3 * rep['extra_delay_s']:g} ms"
             + (f" (the scenario's flight computer adds ~{1e3 * rep['flight_computer_delay_s']:g}"
                " ms: T_c/2 + delay_s; not included unless given with --delay)"
                if rep["flight_computer_delay_s"] else ""),
             "| break | GM (dB) | at (rad/s) | PM (deg) | w_gc (rad/s) | DM (ms) | SM | "
             "crossings gc/pc | unstable CL poles (delay incl.) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for b, m in rep["breaks"].items():
        lines.append(f"| {b} | {m['gm_db']:.2f} | {m['w_pc_radps']:.1f} | {m['pm_deg']:.2f} | "
                     f"{m['w_gc_radps']:.2f} | {1e3 * m['dm_s']:.2f} | {m['sm']:.3f} | "
                     f"{len(m['crossings']['gain_crossover_radps'])}/"
                     f"{len(m['crossings']['phase_crossover_radps'])} | "
                     f"{m['closed_loop_unstable']} |")
        if any(m["limits"].values()):
            lines.append(f"  warning ({b}): an actuator limit is active at this point "
                         f"({m['limits']}): the linearisation is of the clipped servo")
    return "\n".join(lines)


def run_cli(args) -> int:
    """The body of ``marv margins`` (raises config.ConfigError on bad input)."""
    from marv_jax.store import io

    rep = margins_report(args.scenario, at_time=args.at_time, at_q=args.at_q,
                         overrides=args.set, extra_delay_s=args.delay)
    print(format_report(rep))
    if args.out:
        io.write_json(args.out, rep)
        print(f"wrote {args.out}")
    return 0
