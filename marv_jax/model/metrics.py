"""Per-run metrics (model.md §10), computed online inside the scan, and the same from a history.

Roll error is measured against the command's final value γ_f from the command time t_c:
overshoot max(0, sign(Δγ)(γ − γ_f)); rise time 10 %→90 % of Δγ = γ_f − γ_0; settling time: the
last exit from the band |γ − γ_f| ≤ 2 % |Δγ|, from t_c (NaN, status ``not_settled``, when still
outside the band at the end); steady-state error: mean |γ − γ_f| over the last 10 % of the run.
The crossing times (rise, settling, the tracking onset; the command trigger in simulate.py) are
interpolated linearly between the two step boundaries that bracket the crossing
(:func:`crossing_time_s`, docs/model.md §10), so that they converge with the step like the
integration does, not in whole steps.
Actuator use, flight envelope and a status (the first failure seen, with its time; a terminal
failure overrides a non-terminal one) complete a row. Each run also records when its trouble
began (``onset_s``, docs/model.md §10a) and three summaries of the air it met (the wind speed
at its peak and at the command, and its direction there), so that a sensitivity ranking can see
a drawn wind profile.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from marv_jax.model.columns import (
    ONSET_CAUSES,
    REQUIREMENTS_KEY,
    STATUS,
)
from marv_jax.model.types import (
    SIGNAL_UNITS,
    Requirement,
    RequirementReduce,
    RequirementWindow,
)
from marv_jax.numerics import trig
from marv_jax.numerics.tree import pytree_dataclass

SETTLING_BAND = 0.02  # of |Δγ|
RISE_LOW, RISE_HIGH = 0.1, 0.9
STEADY_STATE_FRACTION = 0.1  # last 10 % of the run

# Lost roll control (docs/model.md §10a): the tracking error |γ − γ̄| beyond 90° + |Δγ| for
# 0.25 s without a break. The |Δγ| term keeps a raw step (γ̄ jumps by Δγ at once: the literal
# case starts 40° off and settles) from counting; 90° beyond it is a roll the loop has lost.
DIVERGED_MARGIN_RAD = 0.5 * np.pi
DIVERGED_TIME_S = 0.25
# Onset of trouble: the first |γ − γ̄| > 5°, or the start of the first rate-limit episode longer
# than 0.1 s (healthy crosswind runs touch the limit for up to ≈ 30 ms), whichever is first.
ONSET_ERROR_RAD = float(np.deg2rad(5.0))
ONSET_RATE_LIMIT_S = 0.1
# The hand-over window (docs/model.md §10a): an onset before capture_end_s is a failure to
# capture at the loop closure. It lasts CAPTURE_SETTLE/ω_cap (a critically damped capture
# filter's reference rate is down to 4 % of γ̇_m by then) and at least CAPTURE_MIN_S (the first
# second after the closure: the window without a capture phase), and ends at the command.
CAPTURE_MIN_S = 1.0
CAPTURE_SETTLE = 5.0



@pytree_dataclass
class Running:
    """Running reductions carried through the scan (all scalars)."""

    max_dev_rad: jnp.ndarray
    t_rise_low_s: jnp.ndarray
    t_rise_high_s: jnp.ndarray
    t_last_out_s: jnp.ndarray
    last_out: jnp.ndarray
    ss_sum_rad: jnp.ndarray
    ss_count: jnp.ndarray
    last_err_rad: jnp.ndarray
    max_track_err_rad: jnp.ndarray
    # the running maxima taken while the run is active, stacked (one ``maximum`` and one
    # ``where`` a step for all of them, exact: neither rounds): (len(MAXIMA),), in MAXIMA's
    # order (|r| m, |ṙ| m/s, |F| N, |F ṙ| W, then PEAK_SIGNALS': |α| rad, |β| rad, q Pa,
    # |w_mean|² m²/s², −h m); the time at the position, rate and drive limits (3,), s
    # (:func:`time_above_s`), and their excesses at the previous sample (3,: m, m/s, 1)
    maxima: jnp.ndarray
    limit_time_s: jnp.ndarray
    prev_excess: jnp.ndarray
    t_beyond_s: jnp.ndarray  # start of the current |γ − γ̄| > diverged-bound stretch (+∞: none)
    t_rate_s: jnp.ndarray  # start of the current rate-limit episode (+∞: none)
    onset_s: jnp.ndarray  # +∞ until trouble begins
    onset_cause: jnp.ndarray  # index into ONSET_CAUSES
    wind_cmd_x_mps: jnp.ndarray  # the mean wind's x, z at the command (NaN until then)
    wind_cmd_z_mps: jnp.ndarray
    wind_cmd_mps: jnp.ndarray
    # the previous sample (a step boundary earlier; −∞ before the first), for the interpolated
    # crossing times: its time, roll, signed tracking error γ − γ̄, dynamic pressure, altitude
    prev_t_s: jnp.ndarray
    prev_roll_rad: jnp.ndarray
    prev_track_rad: jnp.ndarray
    prev_q_pa: jnp.ndarray
    prev_alt_m: jnp.ndarray
    # the hand-over (t = 0, the first sample): dynamic pressure and Euler roll rate (NaN before)
    handover_q_pa: jnp.ndarray
    handover_roll_rate_radps: jnp.ndarray
    # the two samples before this one (rows: a step earlier, two steps earlier) of the
    # signals whose maxima are refined by a parabola (PEAK_SIGNALS; NaN before there are any):
    # |α|, |β|, q, |w_mean|², −h; and the mean wind (3,) a step earlier, for the wind at t_c
    prev_peaks: jnp.ndarray
    prev_wind_g_mps: jnp.ndarray
    # the user requirements' reductions (docs/model.md §10b): one (value, samples) pair per
    # requirement (:func:`init_requirements`); () without requirements, so no leaf is added
    user: tuple = ()


def init_running(dtype, requirements: tuple[Requirement, ...] = ()) -> Running:
    """Initial reductions (−∞ maxima, +∞ first-crossing times); ``requirements`` (static
    kinds): their pairs (:func:`init_requirements`)."""
    z = jnp.zeros((), dtype)
    inf = jnp.asarray(jnp.inf, dtype)
    nan = jnp.asarray(jnp.nan, dtype)
    return Running(max_dev_rad=-inf, t_rise_low_s=inf, t_rise_high_s=inf, t_last_out_s=-inf,
                   last_out=jnp.asarray(False), ss_sum_rad=z, ss_count=z, last_err_rad=z,
                   max_track_err_rad=z,
                   maxima=jnp.asarray([0.0] * (len(MAXIMA) - 1) + [-jnp.inf], dtype),
                   limit_time_s=jnp.zeros((3,), dtype), prev_excess=jnp.full((3,), -1.0, dtype),
                   t_beyond_s=inf, t_rate_s=inf, onset_s=inf, onset_cause=z,
                   wind_cmd_x_mps=nan, wind_cmd_z_mps=nan, wind_cmd_mps=nan, prev_t_s=-inf,
                   prev_roll_rad=z, prev_track_rad=z, prev_q_pa=z, prev_alt_m=z,
                   handover_q_pa=nan, handover_roll_rate_radps=nan,
                   prev_peaks=jnp.full((2, len(PEAK_SIGNALS)), jnp.nan, dtype),
                   prev_wind_g_mps=jnp.zeros((3,), dtype),
                   user=init_requirements(requirements, dtype))


# The signals that are not states, whose running maxima (a minimum: −h) a parabola through
# three consecutive samples refines (:func:`parabola_peak`, docs/model.md §10).
PEAK_SIGNALS = ("abs_alpha", "abs_beta", "q", "wind2", "neg_alt")
# Running.maxima's entries: the mass's offset and rate (refined over the step by
# fold_step_extrema), the drive's force and power, then the PEAK_SIGNALS (the last, −h: −∞ at
# the start, the least altitude's negative)
MAXIMA = ("mass_m", "mass_rate_mps", "force_n", "power_w", *PEAK_SIGNALS)


def parabola_peak(y0, y1, y2):
    """The vertex of the parabola through three equally spaced samples where the middle one is
    a discrete maximum (y1 ≥ y0, y1 ≥ y2, curvature y0 − 2y1 + y2 < 0): y1 + (y0 − y2)²/(8(2y1 −
    y0 − y2)), its abscissa within half a step of the middle sample; y1 otherwise (any shape,
    element-wise; NaN inputs give y1). For a smooth signal its error is O(dt³) where the
    sample's is O(dt²); at a corner (a tent y = A − s|t − t_k|, the linear knots of a layered
    wind) it stays below the corner's value A."""
    m = trig.materialize  # every product once, so the sweep and history programs round alike
    y0, y1, y2 = (m(jnp.asarray(v)) for v in (y0, y1, y2))
    curv = m(y0 + y2) - m(2.0 * y1)
    peak = (y1 >= y0) & (y1 >= y2) & (curv < 0)
    safe = m(8.0 * jnp.where(peak, curv, -1.0))
    diff = m(y0 - y2)
    return jnp.where(peak, y1 - m(m(diff * diff) / safe), y1)


@pytree_dataclass
class StepExtrema:
    """The extrema over one step [t, t + dt] of the states the running metrics reduce, from the
    step's dense output (integrate.hermite_extrema; docs/model.md §10), scalars: γ's least and
    largest value (rad), and the largest |r| (m), |ṙ| (m/s) and |γ − γ̄| (rad; NaN: not taken
    over the step, the reference not held in it); NaN where there is no state (the ideal
    actuator's mass)."""

    roll_lo_rad: jnp.ndarray
    roll_hi_rad: jnp.ndarray
    mass_m: jnp.ndarray
    mass_rate_mps: jnp.ndarray
    track_rad: jnp.ndarray


def fold_step_extrema(m: Running, e: StepExtrema, roll_final_rad, sgn, after, active) -> Running:
    """Fold a step's extrema ``e`` into the maxima (docs/model.md §10): the overshoot and the
    tracking error where the step starts after the command (``after``), the mass's offset and
    rate while the run is ``active`` (alive after the step). ``sgn``: the command's direction
    (±1). NaN extrema leave their maxima as they were."""
    def fold(old, new, on):
        return jnp.where(on & ~jnp.isnan(new), jnp.maximum(old, new), old)

    dev = jnp.maximum(sgn * (e.roll_lo_rad - roll_final_rad),
                      sgn * (e.roll_hi_rad - roll_final_rad))
    mass = fold(m.maxima[:2], jnp.stack([e.mass_m, e.mass_rate_mps]), active)
    return dataclasses.replace(
        m, max_dev_rad=fold(m.max_dev_rad, dev, after),
        max_track_err_rad=fold(m.max_track_err_rad, e.track_rad, after),
        maxima=jnp.concatenate([mass, m.maxima[2:]]))


def crossing_time_s(t0_s, y0, t1_s, y1, level):
    """When the straight line through (t0, y0) and (t1, y1) reaches ``level``, s (scalars;
    docs/model.md §10): t0 + (level − y0)/(y1 − y0)·(t1 − t0), the fraction clipped to [0, 1];
    t1 when there is no earlier sample (t0 = −∞) or y1 = y0. The products are materialised
    (trig.materialize) so that XLA cannot contract them into a fused multiply–add in one
    program and not in another: the command time feeds the dynamics, and rows must stay
    bitwise the same in the sweep and history programs. So are the inputs, which are mostly
    products (sgn·(γ − γ₀), 0.1·|Δγ|, i·dt) that XLA would otherwise contract into the
    differences below (measured: a rise time 5e-16 s apart between the two programs)."""
    m = trig.materialize
    t0_s, y0, t1_s, y1, level = (m(jnp.asarray(v)) for v in (t0_s, y0, t1_s, y1, level))
    dy = y1 - y0
    ok = jnp.isfinite(t0_s) & (dy != 0.0)
    frac = m((level - y0) / jnp.where(ok, dy, 1.0))
    frac = jnp.clip(jnp.where(ok, frac, 1.0), 0.0, 1.0)
    return jnp.where(ok, t0_s + m(frac * (t1_s - jnp.where(ok, t0_s, t1_s))), t1_s)


def time_above_s(t0_s, e0, t1_s, e1):
    """How long the straight line through (t0, e0) and (t1, e1) is above 0, s (element-wise;
    docs/model.md §10): t1 − t0 where both samples are positive, the part from or up to the
    interpolated crossing where one is, 0 where neither is or there is no earlier sample
    (t0 = −∞). Continuous in e0 and e1, so a time at a limit moves smoothly with the inputs
    instead of in whole steps (a subset simulation's levels on it do not tie). Products
    materialised for the sweep and history programs to round alike (as
    :func:`crossing_time_s`)."""
    m = trig.materialize
    t0_s, e0, t1_s, e1 = (m(jnp.asarray(v)) for v in (t0_s, e0, t1_s, e1))
    up0, up1 = e0 > 0, e1 > 0
    # a crossing inside the interval (e0 − e1 ≠ 0, of e0's sign); a non-finite excess (a state
    # gone non-finite, a terminal status) adds nothing rather than NaN (materialize: ±∞ → NaN)
    one = (up0 != up1) & jnp.isfinite(e0) & jnp.isfinite(e1)
    pos = jnp.where(up0, e0, e1)
    frac = m(pos / jnp.where(one, jnp.abs(e0 - e1), 1.0))
    frac = jnp.where(one, jnp.clip(frac, 0.0, 1.0), jnp.where(up0 & up1, 1.0, 0.0))
    span = jnp.where(jnp.isfinite(t0_s), t1_s - jnp.where(jnp.isfinite(t0_s), t0_s, t1_s), 0.0)
    return m(frac * span)


def diverged_bound_rad(span_rad):
    """|γ − γ̄| beyond which a run counts as out of control: 90° + the command's largest jump
    ``span_rad`` (|Δγ| of a step or ramp; the largest change of a ``steps`` profile)."""
    return DIVERGED_MARGIN_RAD + span_rad


def is_diverged(m: Running, t_s):
    """Whether the tracking error has stayed beyond the bound for DIVERGED_TIME_S by ``t_s``."""
    return (t_s - m.t_beyond_s) >= DIVERGED_TIME_S


def update_running(m: Running, sig: dict, t_s, t_cmd_s, roll0_rad, roll_final_rad, t_ss_s,
                   active, closed_loop: bool = True, span_rad=None) -> Running:
    """Fold one sample (signals ``sig`` at time ``t_s``) into the reductions.

    ``active`` is False once a fatal failure has frozen the run; ``t_ss_s`` starts the
    steady-state window. ``closed_loop`` (static): the tracking-error episodes (divergence,
    onset) only mean something when an autopilot flies the command. ``span_rad``: the command's
    largest jump (default |γ_f − γ₀|), which sets the divergence bound. The previous sample
    (``prev_*``, a step boundary earlier) and this one bracket the rise, settling and tracking
    onset crossings, which are interpolated (:func:`crossing_time_s`; never before t_c once
    commanded); t_c itself comes interpolated from simulate.post_step.
    """
    def upd(new, old):
        return jnp.where(active, new, old)

    inf = jnp.asarray(jnp.inf, m.onset_s.dtype)
    roll = sig["roll_rad"]
    track_signed = roll - sig["roll_ref_rad"]
    track = jnp.abs(track_signed)
    span = jnp.abs(roll_final_rad - roll0_rad) if span_rad is None else span_rad
    beyond = track > diverged_bound_rad(span)
    at_rate = sig["rate_excess_mps"] > 0
    excess = jnp.stack([sig["position_excess_m"], sig["rate_excess_mps"], sig["drive_excess"]])
    t_beyond = jnp.where(beyond, jnp.minimum(m.t_beyond_s, t_s), inf)
    t_rate = jnp.where(at_rate, jnp.minimum(m.t_rate_s, t_s), inf)
    rate_onset = at_rate & ((t_s - t_rate) >= ONSET_RATE_LIMIT_S)
    track_onset = track > ONSET_ERROR_RAD
    if not closed_loop:
        beyond_ok = jnp.asarray(False)
        t_beyond, track_onset, rate_onset = inf, beyond_ok, beyond_ok
    delta = roll_final_rad - roll0_rad
    sgn = jnp.where(delta >= 0, 1.0, -1.0)
    after = active & (t_s >= t_cmd_s)
    prev_t = m.prev_t_s

    def cross(y0, y1, level):  # the interpolated crossing, not before t_c once commanded
        t = crossing_time_s(prev_t, y0, t_s, y1, level)
        return jnp.where(after, jnp.maximum(t, t_cmd_s), t)

    # the tracking onset: where |γ − γ̄| passes 5° (on the side the error is on now)
    t_track = cross(m.prev_track_rad, track_signed,
                    jnp.where(track_signed >= 0, 1.0, -1.0) * ONSET_ERROR_RAD)
    candidate = jnp.where(rate_onset, t_rate, jnp.where(track_onset, t_track, inf))
    first = jnp.isinf(m.onset_s) & jnp.isfinite(candidate)
    cause = jnp.where(rate_onset, float(ONSET_CAUSES.index("rate_limit")),
                      float(ONSET_CAUSES.index("tracking")))
    latch = jnp.isnan(m.wind_cmd_mps) & (t_s >= t_cmd_s)
    w_now = jnp.stack([sig["mean_wind_x_mps"], sig["mean_wind_y_mps"], sig["mean_wind_z_mps"]])
    wind2 = jnp.sum(trig.materialize(w_now * w_now))
    # the mean wind at t_c: on the line through the sample a step ago and this one (t_c lies
    # between them for a time trigger, up to a step before the earlier for a q or h trigger,
    # whose t_c is known a sample late: extrapolated, fraction clipped to [−1, 1])
    span_t = t_s - prev_t
    lined = jnp.isfinite(prev_t) & (span_t > 0)
    frac = jnp.where(lined, (jnp.where(latch, t_cmd_s, t_s) - jnp.where(lined, prev_t, t_s))
                     / jnp.where(lined, span_t, 1.0), 1.0)
    w_cmd = m.prev_wind_g_mps + trig.materialize(jnp.clip(frac, -1.0, 1.0)
                                                 * (w_now - m.prev_wind_g_mps))
    wx, wz = w_cmd[0], w_cmd[2]
    # the signals that are not states: each sample, and the vertex of the parabola through the
    # two before it and it (PEAK_SIGNALS), which lies within the last two steps
    now = jnp.stack([jnp.abs(sig["alpha_rad"]), jnp.abs(sig["beta_rad"]), sig["q_pa"], wind2,
                     -sig["alt_m"]])
    peaks = jnp.fmax(now, parabola_peak(m.prev_peaks[1], m.prev_peaks[0], now))

    err = roll - roll_final_rad
    progress = sgn * (roll - roll0_rad)
    prev_progress = sgn * (m.prev_roll_rad - roll0_rad)
    band = SETTLING_BAND * jnp.abs(delta)
    out_band = jnp.abs(err) > band
    prev_err = m.prev_roll_rad - roll_final_rad
    prev_out = jnp.isfinite(prev_t) & (jnp.abs(prev_err) > band)
    # the exit from the band: where γ − γ_f passes the band's edge on the side it came from
    t_exit = cross(prev_err, err, jnp.where(prev_err >= 0, 1.0, -1.0) * band)
    low, high = RISE_LOW * jnp.abs(delta), RISE_HIGH * jnp.abs(delta)
    rise_low = after & (progress >= low) & jnp.isinf(m.t_rise_low_s)
    rise_high = after & (progress >= high) & jnp.isinf(m.t_rise_high_s)
    in_ss = after & (t_s >= t_ss_s)
    return Running(
        max_dev_rad=jnp.where(after, jnp.maximum(m.max_dev_rad, sgn * err), m.max_dev_rad),
        t_rise_low_s=jnp.where(rise_low, cross(prev_progress, progress, low), m.t_rise_low_s),
        t_rise_high_s=jnp.where(rise_high, cross(prev_progress, progress, high),
                                m.t_rise_high_s),
        t_last_out_s=jnp.where(after & out_band, t_s,
                               jnp.where(after & prev_out, t_exit, m.t_last_out_s)),
        last_out=jnp.where(after, out_band, m.last_out),
        ss_sum_rad=jnp.where(in_ss, m.ss_sum_rad + jnp.abs(err), m.ss_sum_rad),
        ss_count=jnp.where(in_ss, m.ss_count + 1.0, m.ss_count),
        last_err_rad=jnp.where(after, err, m.last_err_rad),
        max_track_err_rad=jnp.where(after, jnp.maximum(m.max_track_err_rad, track),
                                    m.max_track_err_rad),
        maxima=upd(jnp.maximum(m.maxima, jnp.concatenate([jnp.stack(
            [jnp.abs(sig["mass_z_m"]), jnp.abs(sig["mass_vz_mps"]), sig["mass_force_n"],
             sig["mass_power_w"]]), peaks])), m.maxima),
        limit_time_s=upd(m.limit_time_s + time_above_s(prev_t, m.prev_excess, t_s, excess),
                         m.limit_time_s),
        prev_excess=upd(excess, m.prev_excess),
        t_beyond_s=upd(t_beyond, m.t_beyond_s),
        t_rate_s=upd(t_rate, m.t_rate_s),
        onset_s=upd(jnp.where(first, candidate, m.onset_s), m.onset_s),
        onset_cause=upd(jnp.where(first, cause, m.onset_cause), m.onset_cause),
        wind_cmd_x_mps=upd(jnp.where(latch, wx, m.wind_cmd_x_mps), m.wind_cmd_x_mps),
        wind_cmd_z_mps=upd(jnp.where(latch, wz, m.wind_cmd_z_mps), m.wind_cmd_z_mps),
        wind_cmd_mps=upd(jnp.where(latch, jnp.sqrt(jnp.sum(w_cmd**2)), m.wind_cmd_mps),
                         m.wind_cmd_mps),
        prev_t_s=upd(t_s, m.prev_t_s),
        prev_roll_rad=upd(roll, m.prev_roll_rad),
        prev_track_rad=upd(track_signed, m.prev_track_rad),
        prev_q_pa=upd(sig["q_pa"], m.prev_q_pa),
        prev_alt_m=upd(sig["alt_m"], m.prev_alt_m),
        handover_q_pa=jnp.where(jnp.isnan(m.handover_q_pa), sig["q_pa"], m.handover_q_pa),
        handover_roll_rate_radps=jnp.where(jnp.isnan(m.handover_roll_rate_radps),
                                           sig["roll_rate_radps"], m.handover_roll_rate_radps),
        prev_peaks=upd(jnp.stack([now, m.prev_peaks[0]]), m.prev_peaks),
        prev_wind_g_mps=upd(w_now, m.prev_wind_g_mps),
        user=m.user,
    )


# --- user requirements (docs/model.md §10b) -------------------------------------------------------

_EXTREMA = (RequirementReduce.MAX_ABS, RequirementReduce.MAX, RequirementReduce.MIN)


def init_requirements(requirements: tuple[Requirement, ...], dtype) -> tuple:
    """One (value, samples) pair of scalars per requirement: value −∞ for a maximum, +∞ for a
    minimum, 0 for a sum (mean, integral, time above); samples 0."""
    out = []
    for r in requirements:
        init = {RequirementReduce.MAX_ABS: -jnp.inf, RequirementReduce.MAX: -jnp.inf,
                RequirementReduce.MIN: jnp.inf}.get(r.reduce, 0.0)
        out.append((jnp.asarray(init, dtype), jnp.zeros((), dtype)))
    return tuple(out)


def requirement_signal(r: Requirement, sig: dict):
    """The signal ``r`` reduces at one sample, SI (scalar): γ − γ̄ for the tracking error, else
    the scan's signal of ``types.SIGNAL_UNITS``."""
    key = SIGNAL_UNITS[r.signal][0]
    return sig["roll_rad"] - sig["roll_ref_rad"] if key is None else sig[key]


def in_window(r: Requirement, t_s, t_cmd_s):
    """Whether the sample at ``t_s`` (s) lies in ``r``'s window (bool scalar): always (whole),
    t < t_c (before_command), t ≥ t_c (after_command), from_s ≤ t < to_s (span). ``t_cmd_s``
    is +∞ until the command fires; at the sample where a trigger fires it is already the
    interpolated t_c ≤ t, so that sample is after the command, as the row's command_time_s
    says (docs/model.md §10b)."""
    if r.window == RequirementWindow.WHOLE:
        return jnp.asarray(True)
    if r.window == RequirementWindow.BEFORE_COMMAND:
        return t_s < t_cmd_s
    if r.window == RequirementWindow.AFTER_COMMAND:
        return t_s >= t_cmd_s
    return (t_s >= r.from_s) & (t_s < r.to_s)


def update_requirements(requirements: tuple[Requirement, ...], acc: tuple, sig: dict, t_s,
                        t_cmd_s, active, starts_step: bool = True) -> tuple:
    """Fold the sample at ``t_s`` into each requirement's pair (docs/model.md §10b), while
    ``active`` (the run alive) and in its window. The extrema fold every sample, the final one
    at t_end included; the sums (mean, integral, time above: rectangles of the steps) fold the
    samples that start a step (``starts_step``, static: False for the final sample)."""
    out = []
    for r, (value, n) in zip(requirements, acc, strict=True):
        y = requirement_signal(r, sig)
        take = active & in_window(r, t_s, t_cmd_s)
        if r.reduce in _EXTREMA:
            if r.reduce == RequirementReduce.MAX_ABS:
                new = jnp.maximum(value, jnp.abs(y))
            elif r.reduce == RequirementReduce.MAX:
                new = jnp.maximum(value, y)
            else:
                new = jnp.minimum(value, y)
        elif not starts_step:
            out.append((value, n))
            continue
        elif r.reduce == RequirementReduce.TIME_ABOVE:
            new = value + (y > r.threshold_si).astype(value.dtype)
        else:  # mean, integral: the sum of the samples (× dt, ÷ n at the end)
            new = value + y
        out.append((jnp.where(take, new, value), jnp.where(take, n + 1.0, n)))
    return tuple(out)


def finalize_requirements(requirements: tuple[Requirement, ...], acc: tuple, dt_s) -> dict:
    """The requirements' row values in their columns' units (``types.requirement_unit``):
    degrees for an angle, SI otherwise. An extremum or mean of a window with no sample is NaN;
    an integral or time above of one is 0 (scalars)."""
    out = {}
    for r, (value, n) in zip(requirements, acc, strict=True):
        factor = SIGNAL_UNITS[r.signal][2]
        if r.reduce in _EXTREMA:
            v = jnp.where(n > 0, value, jnp.nan) * factor
        elif r.reduce == RequirementReduce.MEAN:
            v = jnp.where(n > 0, value / jnp.where(n > 0, n, 1.0), jnp.nan) * factor
        elif r.reduce == RequirementReduce.INTEGRAL:
            v = value * dt_s * factor
        else:
            v = value * dt_s
        out[r.name] = v
    return out


def capture_end_s(t_cmd_s, capture_omega_radps=None):
    """The end of the hand-over window, s (docs/model.md §10a): max(CAPTURE_MIN_S,
    CAPTURE_SETTLE/ω_cap), or CAPTURE_MIN_S without a capture phase (``capture_omega_radps``
    None), and never past the command time."""
    end = jnp.asarray(CAPTURE_MIN_S)
    if capture_omega_radps is not None:
        end = jnp.maximum(end, CAPTURE_SETTLE / capture_omega_radps)
    return jnp.minimum(end, t_cmd_s)


def finalize(m: Running, *, dt_s, t_cmd_s, roll0_rad, roll_final_rad, status, status_t_s,
             t_end_s, closed_loop: bool = True, capture_omega_radps=None,
             requirements: tuple[Requirement, ...] = ()):
    """Metrics dict of scalars and the final status code (docs/model.md §10).

    ``requirements`` (static kinds): their values (:func:`finalize_requirements`) under the
    key ``columns.REQUIREMENTS_KEY`` (a dict name → scalar; absent without requirements).

    ``closed_loop`` (static): the roll-tracking statuses (trigger never reached, never settled)
    only apply when an autopilot flies the command. ``capture_omega_radps``: the run's capture
    bandwidth (None without a capture phase), for ``capture_end_s``.
    """
    delta = jnp.abs(roll_final_rad - roll0_rad)
    safe_delta = jnp.where(delta > 0, delta, jnp.nan)
    overshoot = jnp.maximum(0.0, m.max_dev_rad)
    overshoot = jnp.where(jnp.isfinite(m.max_dev_rad), overshoot, jnp.nan)
    triggered = jnp.isfinite(t_cmd_s)
    settled = triggered & ~m.last_out
    settling = jnp.where(jnp.isfinite(m.t_last_out_s), m.t_last_out_s - t_cmd_s, 0.0)
    settling = jnp.where(settled, settling, jnp.nan)
    rise = jnp.where(jnp.isfinite(m.t_rise_high_s) & jnp.isfinite(m.t_rise_low_s),
                     m.t_rise_high_s - m.t_rise_low_s, jnp.nan)
    ok = (status == STATUS["ok"]) & closed_loop
    status = jnp.where(ok & ~triggered, STATUS["trigger_not_reached"], status)
    status_t_s = jnp.where(ok & ~triggered, t_end_s, status_t_s)
    ok = (status == STATUS["ok"]) & closed_loop
    status = jnp.where(ok & ~settled, STATUS["not_settled"], status)
    status_t_s = jnp.where(ok & ~settled, t_end_s, status_t_s)
    deg = 180.0 / jnp.pi
    peak = dict(zip(MAXIMA, (m.maxima[i] for i in range(len(MAXIMA))), strict=True))
    metrics = {
        "overshoot_deg": overshoot * deg,
        "overshoot_pct": 100.0 * overshoot / safe_delta,
        "rise_time_s": rise,
        "settling_time_s": settling,
        "steady_state_error_deg": jnp.where(m.ss_count > 0, m.ss_sum_rad / m.ss_count,
                                            jnp.nan) * deg,
        "final_error_deg": jnp.where(triggered, m.last_err_rad, jnp.nan) * deg,
        "max_tracking_error_deg": m.max_track_err_rad * deg,
        "peak_mass_offset_m": peak["mass_m"],
        "peak_mass_rate_mps": peak["mass_rate_mps"],
        "saturation_time_s": m.limit_time_s[0],
        "rate_limit_time_s": m.limit_time_s[1],
        "max_alpha_deg": peak["abs_alpha"] * deg,
        "max_beta_deg": peak["abs_beta"] * deg,
        "max_q_pa": peak["q"],
        "min_alt_m": -peak["neg_alt"],
        "command_time_s": jnp.where(triggered, t_cmd_s, jnp.nan),
        "status_time_s": jnp.where(status == STATUS["ok"], jnp.nan, status_t_s),
        "onset_s": jnp.where(jnp.isfinite(m.onset_s), m.onset_s, jnp.nan),
        "peak_mass_force_n": peak["force_n"],
        "peak_mass_power_w": peak["power_w"],
        "drive_limit_time_s": m.limit_time_s[2],
        "capture_end_s": capture_end_s(t_cmd_s, capture_omega_radps),
        "handover_q_pa": m.handover_q_pa,
        "handover_roll_rate_dps": m.handover_roll_rate_radps * deg,
        "onset_cause_code": m.onset_cause,
        "max_wind_mps": jnp.sqrt(peak["wind2"]),
        "wind_at_command_mps": m.wind_cmd_mps,
        "wind_dir_at_command_deg": jnp.mod(
            jnp.arctan2(m.wind_cmd_z_mps, m.wind_cmd_x_mps) * deg, 360.0),
    }
    if requirements:
        metrics[REQUIREMENTS_KEY] = finalize_requirements(requirements, m.user, dt_s)
    return metrics, status


def flat_row(values: dict) -> dict[str, float]:
    """One run's finalized metrics (host values) as a flat row of floats: the requirements'
    (under ``columns.REQUIREMENTS_KEY``) each under its own name, after the others."""
    row = {k: float(v) for k, v in values.items() if k != REQUIREMENTS_KEY}
    row.update({k: float(v) for k, v in values.get(REQUIREMENTS_KEY, {}).items()})
    return row


def labels(values: dict) -> dict[str, np.ndarray]:
    """The string columns of :data:`LABEL_COLUMNS` from a batch of finalized metrics (numpy):
    ``onset_cause`` (none | tracking | rate_limit) and ``onset_phase`` (none | capture |
    before_command | after_command: the onset against the hand-over window ``capture_end_s``
    and the command time, before it when never commanded)."""
    onset = np.asarray(values["onset_s"], dtype=np.float64)
    cmd = np.asarray(values["command_time_s"], dtype=np.float64)
    code = np.asarray(values["onset_cause_code"], dtype=np.float64)
    none = ~np.isfinite(onset)
    cause = np.array(ONSET_CAUSES, dtype=object)[np.where(none, 0, code.astype(np.int64))]
    before = np.isnan(cmd) | (onset < np.where(np.isnan(cmd), np.inf, cmd))
    capture = before & (onset < np.asarray(values.get("capture_end_s", -np.inf), dtype=float))
    phase = np.where(none, "none", np.where(capture, "capture", np.where(
        before, "before_command", "after_command")))
    return {"onset_phase": phase.astype(str), "onset_cause": cause.astype(str)}


def _crossing_np(t0, y0, t1, y1, level) -> float:
    """numpy twin of :func:`crossing_time_s` (t0 None: no earlier sample)."""
    if t0 is None or y1 == y0:
        return float(t1)
    return float(t0 + min(max((level - y0) / (y1 - y0), 0.0), 1.0) * (t1 - t0))


def _hermite_max(t, y, dydt) -> float:
    """The largest value of scipy's piecewise cubic Hermite interpolant through the samples
    (t, y) with slopes ``dydt``: at a sample or at a root of its derivative (numpy)."""
    from scipy.interpolate import CubicHermiteSpline

    if t.size < 2:
        return float(np.max(y)) if y.size else np.nan
    spline = CubicHermiteSpline(t, y, dydt)
    roots = spline.derivative().roots(extrapolate=False)
    roots = roots[np.isfinite(roots)]
    return float(max(np.max(y), np.max(spline(roots)) if roots.size else -np.inf))


def from_history(t_s, roll_rad, roll_ref_rad, *, t_cmd_s, roll0_rad, roll_final_rad, t_end_s,
                 roll_rate_radps=None):
    """The roll metrics of docs/model.md §10 from a saved history (numpy; an independent check).

    Uses every sample of the history (save every step to compare with the online metrics); the
    crossing times are interpolated between a sample and the one before it, as online. With
    ``roll_rate_radps`` (the Euler roll rate at each sample) the overshoot is the maximum of
    scipy's ``CubicHermiteSpline`` through the samples after t_c, the online dense output's
    twin (whose slope at a step's end is the RK4's k₄, not the rate at the next sample: they
    differ by the local error); without it, the largest sample.
    """
    t = np.asarray(t_s)
    roll = np.asarray(roll_rad)
    after = t >= t_cmd_s
    delta = roll_final_rad - roll0_rad
    sgn = 1.0 if delta >= 0 else -1.0
    err = roll - roll_final_rad
    ea = err[after]
    dev = np.max(sgn * ea) if ea.size else np.nan
    if roll_rate_radps is not None and ea.size:
        dev = _hermite_max(t[after], sgn * ea, sgn * np.asarray(roll_rate_radps)[after])
    overshoot = max(0.0, dev)
    progress = sgn * (roll - roll0_rad)
    idx = np.nonzero(after)[0]

    def crossing(k, y, level):  # sample k (after t_c) and the one before it
        t0, y0 = (t[k - 1], y[k - 1]) if k > 0 else (None, None)
        return max(_crossing_np(t0, y0, t[k], y[k], level), t_cmd_s)

    def first_at(level):
        hit = idx[progress[idx] >= level]
        return crossing(hit[0], progress, level) if hit.size else np.nan

    rise = first_at(RISE_HIGH * abs(delta)) - first_at(RISE_LOW * abs(delta))
    band = SETTLING_BAND * abs(delta)
    out = np.abs(err) > band
    if not idx.size or out[idx[-1]]:
        settling = np.nan
    else:
        # the last out-of-band sample after t_c, or the last exit into the band (an in-band
        # sample after t_c whose predecessor was out), whichever is later
        exits = [k for k in idx if not out[k] and k > 0 and out[k - 1]]
        if exits:
            k = exits[-1]
            settling = crossing(k, err, np.sign(err[k - 1]) * band) - t_cmd_s
        else:
            settling = 0.0
    ss = after & (t >= (1.0 - STEADY_STATE_FRACTION) * t_end_s)
    deg = 180.0 / np.pi
    return {
        "overshoot_deg": overshoot * deg,
        "overshoot_pct": 100.0 * overshoot / abs(delta) if delta != 0 else np.nan,
        "rise_time_s": rise,
        "settling_time_s": settling,
        "steady_state_error_deg": np.mean(np.abs(err[ss])) * deg if ss.any() else np.nan,
        "final_error_deg": ea[-1] * deg if ea.size else np.nan,
        "max_tracking_error_deg": np.max(np.abs(roll - np.asarray(roll_ref_rad))[after]) * deg,
    }
