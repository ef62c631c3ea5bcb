"""The closed-loop model of marv_jax written once more, without JAX, for the baselines.

Same equations as the engine (docs/model.md §1–7, §10) for the benchmark scenario's static switches
(TLC with feed-forward, pseudo-differentiator reference, shaped ramp command, dynamic-pressure
trigger, servo with limits, aerodynamics + gravity + wind on, constant bandwidth, α̇/β̇ terms
off): US76 layers, Table 1 wind, aero eqs. (11)/(14), two-body eqs. (10)/(13) with the adjugate
3×3 solve, the servo, the TLC law with the hand-derived a1, a2, the pseudo-differentiators and
prefilter, the q-trigger latch, the failure checks and the running metrics of ``post_step``.

The code is written against scalar *or* array operands: the NumPy baseline runs it on state
rows of shape (N,) (``x[i]`` is one state component of every sample), the Numba baseline
re-executes this same source with scalar primitives (``where``, ``layer``, ``wind_envelope``,
``all_finite``, ``sign``) and ``njit``s every function, so ``x[i]`` is one float. Arrays:

* ``x`` (NX, ...): the continuous state, ravel order of ``marv_jax.model.dynamics.State``;
* ``d`` (ND, ...): the discrete carry (latched command time, alive, status, metrics);
* ``prm`` (NP, ...): the parameters (index constants below), rows scalar or per sample;
* ``sig`` (NS, ...): the signals of a vector-field evaluation that ``post`` folds in.
"""

from __future__ import annotations

import numpy as np
from numpy import abs as fabs  # noqa: F401  (re-bound by the Numba loader)
from numpy import (
    arcsin,
    arctan2,
    cos,
    exp,
    isinf,
    log,
    logical_not,
    maximum,
    minimum,
    sin,
    sqrt,
    tan,
)

# --- constants of the engine (marv_jax.model.atmosphere, marv_jax.model.simulate, marv_jax.numerics
G0 = 9.80665
EARTH_RADIUS = 6_371_000.0
R0_GEOPOTENTIAL = 6_356_766.0
R_AIR = 8.31432 / 0.0289644
LAYER_BASE = np.array([0.0, 11_000.0, 20_000.0, 32_000.0, 47_000.0, 51_000.0, 71_000.0, 84_852.0])
LAYER_LAPSE = np.array([-6.5e-3, 0.0, 1.0e-3, 2.8e-3, 0.0, -2.8e-3, -2.0e-3, 0.0])


def _layer_bases():
    t, p = [288.15], [101_325.0]
    for i in range(len(LAYER_BASE) - 1):
        dh = LAYER_BASE[i + 1] - LAYER_BASE[i]
        lapse = LAYER_LAPSE[i]
        t_top = t[i] + lapse * dh
        if lapse == 0.0:
            p.append(p[i] * np.exp(-G0 * dh / (R_AIR * t[i])))
        else:
            p.append(p[i] * (t_top / t[i]) ** (-G0 / (R_AIR * lapse)))
        t.append(t_top)
    return np.array(t), np.array(p)


LAYER_T, LAYER_P = _layer_bases()
WIND_ALT = np.array([1, 3, 5, 7, 9, 11, 12, 13, 14, 15, 20, 30, 40, 50, 80]) * 1000.0
WIND_SPEED = np.array([28, 38, 56, 68, 88, 88, 92, 88, 88, 70, 41, 60, 90, 120, 120], dtype=float)
MIN_SPEED = 1e-6
MIN_GF = 1e-6
SINGULAR_COS = 1e-2
SETTLING_BAND = 0.02
RISE_LOW, RISE_HIGH = 0.1, 0.9
STEADY_STATE_FRACTION = 0.1
STATUS_NONFINITE, STATUS_SINGULAR, STATUS_GROUND, STATUS_STROKE = 1, 2, 3, 4
STATUS_TRIGGER_NOT_REACHED, STATUS_NOT_SETTLED = 5, 6

# --- parameter indices -------------------------------------------------------------------------
_PARAMS = """
M m JX JY JZ JM0 LEN AREA TRACK
CX0 CXA2 CXB2 CY0 CYA CZ0 CZB MX0 MXB MXWX MXWY MYB MYWY MZ0 MZA MZWZ
DENSITY WSCALE WAZ
WA ZA RDMAX RMAX RSTOP
ROLL0
QOFF QSTEP QSTEPT QAMP QFREQ QPHASE
ZETA WN WDIFF
FINAL RATE WC ZC TRIGQ
NM Nm NJX NJY NJZ NJM0 NLEN NAREA NTRACK
NCX0 NCXA2 NCXB2 NCY0 NCYA NCZ0 NCZB NMX0 NMXB NMXWX NMXWY NMYB NMYWY NMZ0 NMZA NMZWZ
NDENSITY
""".split()
for _i, _name in enumerate(_PARAMS):
    globals()["P_" + _name] = _i
NP = len(_PARAMS)
(P_M, P_m, P_JX, P_JY, P_JZ, P_JM0, P_LEN, P_AREA, P_TRACK, P_CX0, P_CXA2, P_CXB2, P_CY0, P_CYA,
 P_CZ0, P_CZB, P_MX0, P_MXB, P_MXWX, P_MXWY, P_MYB, P_MYWY, P_MZ0, P_MZA, P_MZWZ, P_DENSITY,
 P_WSCALE, P_WAZ, P_WA, P_ZA, P_RDMAX, P_RMAX, P_RSTOP, P_ROLL0, P_QOFF, P_QSTEP, P_QSTEPT,
 P_QAMP, P_QFREQ, P_QPHASE, P_ZETA, P_WN, P_WDIFF, P_FINAL, P_RATE, P_WC, P_ZC, P_TRIGQ, P_NM,
 P_Nm, P_NJX, P_NJY, P_NJZ, P_NJM0, P_NLEN, P_NAREA, P_NTRACK, P_NCX0, P_NCXA2, P_NCXB2, P_NCY0,
 P_NCYA, P_NCZ0, P_NCZB, P_NMX0, P_NMXB, P_NMXWX, P_NMXWY, P_NMYB, P_NMYWY, P_NMZ0, P_NMZA,
 P_NMZWZ, P_NDENSITY) = range(NP)
P_AERO, P_NAERO, P_VEHICLE, P_NVEHICLE = P_CX0, P_NCX0, P_M, P_NM  # first index of each block

# --- state, discrete carry and signal indices ---------------------------------------------------
NX = 20  # pos 0–2, vel 3–5, (ϑ, ψ, γ) 6–8, ω 9–11, (q, r) 12–13, (q̇, ṙ) 14–15, ctrl 16–19
(D_TCMD, D_ALIVE, D_STATUS, D_STATUS_T, D_MAX_DEV, D_T_RISE_LOW, D_T_RISE_HIGH, D_T_LAST_OUT,
 D_LAST_OUT, D_SS_SUM, D_SS_COUNT, D_LAST_ERR, D_MAX_TRACK, D_PEAK_MASS, D_PEAK_RATE, D_SAT,
 D_RATE, D_MAX_ALPHA, D_MAX_BETA, D_MAX_Q, D_MIN_ALT, D_PREV_T, D_PREV_ROLL, D_PREV_Q) = range(24)
ND = 24  # D_PREV_*: the previous sample, for the interpolated crossing times
(S_ROLL, S_ROLL_REF, S_MASS_Z, S_MASS_VZ, S_AT_POS, S_AT_RATE, S_ALPHA, S_BETA, S_Q,
 S_ALT) = range(10)
NS = 10


# --- primitives (the Numba loader re-binds these to scalar versions) ------------------------------
where = np.where
sign = np.sign


def layer(hgp):
    """US76 layer of geopotential altitude ``hgp``: (base, lapse, T_base, p_base)."""
    idx = np.clip(np.searchsorted(LAYER_BASE, hgp, side="right") - 1, 0, len(LAYER_BASE) - 1)
    return LAYER_BASE[idx], LAYER_LAPSE[idx], LAYER_T[idx], LAYER_P[idx]


def wind_envelope(h):
    """Table 1 W(h), linear in altitude, end values held (the formula of ``jnp.interp``)."""
    i = np.clip(np.searchsorted(WIND_ALT, h, side="right"), 1, len(WIND_ALT) - 1)
    f = WIND_SPEED[i - 1] + ((h - WIND_ALT[i - 1]) / (WIND_ALT[i] - WIND_ALT[i - 1])) * (
        WIND_SPEED[i] - WIND_SPEED[i - 1])
    f = np.where(h < WIND_ALT[0], WIND_SPEED[0], f)
    return np.where(h > WIND_ALT[-1], WIND_SPEED[-1], f)


def all_finite(x):
    return np.all(np.isfinite(x), axis=0)


def clip(v, lo, hi):
    return minimum(maximum(v, lo), hi)


# --- the model ---------------------------------------------------------------------------------

def cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


def air_data(vx, vy, vz):
    """|v_a|, α = −atan2(v_y, v_x), β = asin(v_z/|v_a|) (docs/model.md §1)."""
    speed = sqrt(vx * vx + vy * vy + vz * vz)
    safe = maximum(speed, MIN_SPEED)
    return speed, -arctan2(vy, vx), arcsin(clip(vz / safe, -1.0, 1.0))


def aero_force(prm, a, area, q, alpha, beta):
    """Paper eq. (11): coefficients in velocity axes rotated to body axes, N (aero block ``a``)."""
    f0 = -(prm[a + 0] + prm[a + 1] * alpha * alpha + prm[a + 2] * beta * beta)
    f1 = prm[a + 3] + prm[a + 4] * alpha
    f2 = prm[a + 5] + prm[a + 6] * beta
    sa, ca, sb, cb = sin(alpha), cos(alpha), sin(beta), cos(beta)
    qs = q * area
    return (qs * (ca * cb * f0 + sa * f1 - ca * sb * f2),
            qs * (-sa * cb * f0 + ca * f1 + sa * sb * f2),
            qs * (sb * f0 + cb * f2))


def aero_moment(prm, a, length, area, q, speed, alpha, beta, w0, w1, w2):
    """Paper eq. (14) about O, N·m (α̇, β̇ terms zero)."""
    k = length / maximum(speed, MIN_SPEED)
    wb0, wb1, wb2 = w0 * k, w1 * k, w2 * k
    qsl = q * area * length
    return (qsl * (prm[a + 7] + prm[a + 8] * beta + prm[a + 9] * wb0 + prm[a + 10] * wb1),
            qsl * (prm[a + 11] * beta + prm[a + 12] * wb1),
            qsl * (prm[a + 13] + prm[a + 14] * alpha + prm[a + 15] * wb2))


def angular_acceleration(prm, v, w0, w1, w2, p0, p1, p2, pd0, pd1, pd2, pdd0, pdd1, pdd2,
                         m0, m1, m2, f0, f1, f2):
    """ω̇ from paper eq. (13) (model.md §5), J_s ω̇ = rhs solved by the adjugate (vehicle block v)."""
    big, small = prm[v + 0], prm[v + 1]
    mu = big * small / (big + small)
    eps = small / (big + small)
    jm0 = prm[v + 5]
    pp = p0 * p0 + p1 * p1 + p2 * p2
    a00 = prm[v + 2] + jm0 + mu * (pp - p0 * p0)
    a11 = prm[v + 3] + jm0 + mu * (pp - p1 * p1)
    a22 = prm[v + 4] + jm0 + mu * (pp - p2 * p2)
    a01 = mu * (-p0 * p1)
    a02 = mu * (-p0 * p2)
    a12 = mu * (-p1 * p2)
    h0 = a00 * w0 + a01 * w1 + a02 * w2
    h1 = a01 * w0 + a11 * w1 + a12 * w2
    h2 = a02 * w0 + a12 * w1 + a22 * w2
    c0, c1, c2 = cross(p0, p1, p2, f0, f1, f2)
    e0, e1, e2 = cross(p0, p1, p2, pdd0, pdd1, pdd2)
    g0, g1, g2 = cross(w0, w1, w2, pd0, pd1, pd2)
    k0, k1, k2 = cross(p0, p1, p2, g0, g1, g2)
    j0, j1, j2 = cross(w0, w1, w2, h0, h1, h2)
    b0 = m0 - eps * c0 - mu * e0 - 2.0 * mu * k0 - j0
    b1 = m1 - eps * c1 - mu * e1 - 2.0 * mu * k1 - j1
    b2 = m2 - eps * c2 - mu * e2 - 2.0 * mu * k2 - j2
    # the adjugate of the symmetric J_s (as marv_jax.model.dynamics.solve_sym3)
    c00 = a11 * a22 - a12 * a12
    c01 = a12 * a02 - a01 * a22
    c02 = a01 * a12 - a11 * a02
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    return ((c00 * b0 + c01 * b1 + c02 * b2) / det,
            (c01 * b0 + c11 * b1 + c12 * b2) / det,
            (c02 * b0 + c12 * b1 + c22 * b2) / det)


def roll_coupling(th, th_dot, wy, wz, wy_dot, wz_dot, gamma, gamma_dot):
    """f_f(γ, γ̇) of paper eq. (18), corrected (docs/model.md §7)."""
    tan_th = tan(th)
    sec2 = 1.0 + tan_th * tan_th
    sg, cg = sin(gamma), cos(gamma)
    return (-th_dot * sec2 * (wy * cg - wz * sg)
            - tan_th * (wy_dot * cg - wy * gamma_dot * sg - wz_dot * sg - wz * gamma_dot * cg))


def roll_coupling_jacobian_hand(th, th_dot, wy, wz, wy_dot, wz_dot, gamma, gamma_dot):
    """The corrected hand-derived a1, a2 of docs/model.md §7."""
    tan_th = tan(th)
    sec2 = 1.0 + tan_th * tan_th
    sg, cg = sin(gamma), cos(gamma)
    a1 = (th_dot * sec2 * (wy * sg + wz * cg)
          + tan_th * (wy_dot * sg + wy * gamma_dot * cg + wz_dot * cg - wz * gamma_dot * sg))
    a2 = tan_th * (wy * sg + wz * cg)
    return a1, a2


def rhs(x, t, prm, d, dx, sig):
    """dx/dt of the closed loop at (x, t) with the discrete carry ``d`` held (writes dx, sig)."""
    th, ps, ga = x[6], x[7], x[8]
    w0, w1, w2 = x[9], x[10], x[11]
    q_m, r_m, qd_m, rd_m = x[12], x[13], x[14], x[15]
    sth, cth, sps, cps, sga, cga = sin(th), cos(th), sin(ps), cos(ps), sin(ga), cos(ga)
    # C_g^b (docs/model.md §1)
    c00, c01, c02 = cth * cps, sth, -cth * sps
    c10, c11, c12 = -cga * sth * cps + sga * sps, cga * cth, cga * sth * sps + sga * cps
    c20, c21, c22 = sga * sth * cps + cga * sps, -sga * cth, -sga * sth * sps + cga * cps
    alt = x[1]
    # US76 (docs/model.md §3)
    hgp = R0_GEOPOTENTIAL * alt / (R0_GEOPOTENTIAL + alt)
    base, lapse, t_base, p_base = layer(hgp)
    dh = hgp - base
    temp = t_base + lapse * dh
    iso = lapse == 0.0
    safe_lapse = where(iso, 1.0, lapse)
    log_ratio = where(iso, -G0 * dh / (R_AIR * t_base),
                      (-G0 / (R_AIR * safe_lapse)) * log(temp / t_base))
    rho_std = p_base * exp(log_ratio) / (R_AIR * temp)
    # wind (Table 1) and gravity
    w = prm[P_WSCALE] * wind_envelope(alt)
    wgx, wgz = w * cos(prm[P_WAZ]), w * sin(prm[P_WAZ])
    g = G0 * (EARTH_RADIUS / (EARTH_RADIUS + alt)) ** 2
    total = prm[P_M] + prm[P_m]
    # air data (docs/model.md §1, §4)
    ux, uy, uz = x[3] - wgx, x[4], x[5] - wgz
    vax = c00 * ux + c01 * uy + c02 * uz
    vay = c10 * ux + c11 * uy + c12 * uz
    vaz = c20 * ux + c21 * uy + c22 * uz
    speed, alpha, beta = air_data(vax, vay, vaz)
    q = 0.5 * (prm[P_DENSITY] * rho_std) * speed * speed
    # Euler rates (paper eq. 16)
    tan_th = sth / cth
    lateral = w1 * cga - w2 * sga
    th_dot = w1 * sga + w2 * cga
    ps_dot = lateral / cth
    ga_dot = w0 - tan_th * lateral
    # command: ramp from roll0 at the latched time (docs/model.md §8)
    roll0 = prm[P_ROLL0]
    tau = t - d[D_TCMD]
    delta = prm[P_FINAL] - roll0
    value = roll0 + sign(delta) * minimum(prm[P_RATE] * maximum(tau, 0.0), fabs(delta))
    u = where(tau >= 0.0, value, roll0)
    # reference: prefilter, then the two pseudo-differentiators (paper eq. 21)
    pf, pf_dot, d1, d2 = x[16], x[17], x[18], x[19]
    wc = prm[P_WC]
    pf_ddot = wc * wc * (u - pf) - 2.0 * prm[P_ZC] * wc * pf_dot
    gbar = pf
    gbar_dot = prm[P_WDIFF] * (gbar - d1)
    gbar_ddot = prm[P_WDIFF] * (gbar_dot - d2)
    # open-loop command of the q axis
    q_c = (prm[P_QOFF] + prm[P_QSTEP] * (t >= prm[P_QSTEPT])
           + prm[P_QAMP] * sin(2.0 * np.pi * prm[P_QFREQ] * t + prm[P_QPHASE]))
    # TLC (docs/model.md §7): the controller's nominal model at the measured condition
    nv, na = P_NVEHICLE, P_NAERO
    px = prm[P_NTRACK]
    vbx = c00 * x[3] + c01 * x[4] + c02 * x[5]
    vby = c10 * x[3] + c11 * x[4] + c12 * x[5]
    vbz = c20 * x[3] + c21 * x[4] + c22 * x[5]
    speed_n, alpha_n, beta_n = air_data(vbx, vby, vbz)
    q_n = 0.5 * (prm[P_NDENSITY] * rho_std) * speed_n * speed_n
    fn0, fn1, fn2 = aero_force(prm, na, prm[P_NAREA], q_n, alpha_n, beta_n)
    mn0, mn1, mn2 = aero_moment(prm, na, prm[P_NLEN], prm[P_NAREA], q_n, speed_n, alpha_n, beta_n,
                                w0, w1, w2)
    _, wyd_n, wzd_n = angular_acceleration(prm, nv, w0, w1, w2, px, q_m, r_m, 0.0, qd_m, rd_m,
                                           0.0, 0.0, 0.0, mn0, mn1, mn2, fn0, fn1, fn2)
    nbig, nsmall = prm[P_NM], prm[P_Nm]
    j_xx = prm[P_NJX] + prm[P_NJM0] + nbig * nsmall / (nbig + nsmall) * (
        (px * px + q_m * q_m + r_m * r_m) - px * px)
    g_f = nsmall / (nbig + nsmall) * fn1 / j_xx
    g_s = where(fabs(g_f) < MIN_GF, where(g_f < 0, -MIN_GF, MIN_GF), g_f)
    wn = prm[P_WN]
    lam1 = wn * wn
    lam2 = 2.0 * prm[P_ZETA] * wn
    a1, a2 = roll_coupling_jacobian_hand(th, th_dot, w1, w2, wyd_n, wzd_n, gbar, gbar_dot)
    k1 = (-lam1 - a1) / g_s
    k2 = (-lam2 - a2) / g_s
    r_bar = (gbar_ddot - roll_coupling(th, th_dot, w1, w2, wyd_n, wzd_n, gbar, gbar_dot)) / g_s
    r_c = r_bar + k1 * (ga - gbar) + k2 * (ga_dot - gbar_dot)
    # servo with position and rate limits (docs/model.md §6), both axes
    wa, za, rdmax, rmax = prm[P_WA], prm[P_ZA], prm[P_RDMAX], prm[P_RMAX]
    gain = wa / (2.0 * za)
    demand_q = gain * (clip(q_c, -rmax, rmax) - q_m)
    demand_r = gain * (clip(r_c, -rmax, rmax) - r_m)
    qdd = 2.0 * za * wa * (clip(demand_q, -rdmax, rdmax) - qd_m)
    rdd = 2.0 * za * wa * (clip(demand_r, -rdmax, rdmax) - rd_m)
    # plant aerodynamics (eqs. 11, 14) and two-body dynamics (eqs. 13, 10)
    area, length = prm[P_AREA], prm[P_LEN]
    f0, f1, f2 = aero_force(prm, P_AERO, area, q, alpha, beta)
    m0, m1, m2 = aero_moment(prm, P_AERO, length, area, q, speed, alpha, beta, w0, w1, w2)
    p0 = prm[P_TRACK]
    wd0, wd1, wd2 = angular_acceleration(prm, P_VEHICLE, w0, w1, w2, p0, q_m, r_m, 0.0, qd_m,
                                         rd_m, 0.0, qdd, rdd, m0, m1, m2, f0, f1, f2)
    a0, a1_, a2_ = cross(wd0, wd1, wd2, p0, q_m, r_m)
    b0, b1, b2 = cross(w0, w1, w2, p0, q_m, r_m)
    b0, b1, b2 = cross(w0, w1, w2, b0, b1, b2)
    e0, e1, e2 = cross(w0, w1, w2, 0.0, qd_m, rd_m)
    rel0 = a0 + b0 + 2.0 * e0
    rel1 = a1_ + b1 + 2.0 * e1 + qdd
    rel2 = a2_ + b2 + 2.0 * e2 + rdd
    small = prm[P_m]
    # C_b^g (F_b − m rel) + G_g, divided by M + m
    h0, h1, h2 = f0 - small * rel0, f1 - small * rel1, f2 - small * rel2
    dx[0], dx[1], dx[2] = x[3], x[4], x[5]
    dx[3] = (c00 * h0 + c10 * h1 + c20 * h2) / total
    dx[4] = (c01 * h0 + c11 * h1 + c21 * h2 - total * g) / total
    dx[5] = (c02 * h0 + c12 * h1 + c22 * h2) / total
    dx[6], dx[7], dx[8] = th_dot, ps_dot, ga_dot
    dx[9], dx[10], dx[11] = wd0, wd1, wd2
    dx[12], dx[13], dx[14], dx[15] = qd_m, rd_m, qdd, rdd
    dx[16], dx[17], dx[18], dx[19] = pf_dot, pf_ddot, gbar_dot, gbar_ddot
    sig[S_ROLL] = ga
    sig[S_ROLL_REF] = gbar
    sig[S_MASS_Z] = r_m
    sig[S_MASS_VZ] = rd_m
    sig[S_AT_POS] = where(fabs(r_c) > rmax, 1.0, 0.0)
    sig[S_AT_RATE] = where(fabs(demand_r) > rdmax, 1.0, 0.0)
    sig[S_ALPHA] = alpha
    sig[S_BETA] = beta
    sig[S_Q] = q
    sig[S_ALT] = alt


def rk4_step(x, t, dt, prm, d, xs, k, acc, sig, sig_stage):
    """Classical RK4 from (x, t): ``acc`` ← x(t + dt); ``sig`` ← the signals at (x, t)."""
    h2, h3 = 0.5 * dt, dt
    w1, w2 = (1.0 / 6.0) * dt, (1.0 / 3.0) * dt
    rhs(x, t, prm, d, k, sig)
    for i in range(NX):
        acc[i] = x[i] + w1 * k[i]
        xs[i] = x[i] + h2 * k[i]
    rhs(xs, t + h2, prm, d, k, sig_stage)
    for i in range(NX):
        acc[i] = acc[i] + w2 * k[i]
        xs[i] = x[i] + h2 * k[i]
    rhs(xs, t + h2, prm, d, k, sig_stage)
    for i in range(NX):
        acc[i] = acc[i] + w2 * k[i]
        xs[i] = x[i] + h3 * k[i]
    rhs(xs, t + h3, prm, d, k, sig_stage)
    for i in range(NX):
        acc[i] = acc[i] + w1 * k[i]


def crossing(t0, y0, t1, y1, level):
    """marv_jax.model.metrics.crossing_time_s: the line through (t0, y0), (t1, y1) at
    ``level``."""
    dy = y1 - y0
    ok = logical_not(isinf(t0)) & (dy != 0.0)
    frac = (level - y0) / where(ok, dy, 1.0)
    frac = minimum(maximum(where(ok, frac, 1.0), 0.0), 1.0)
    return where(ok, t0 + frac * (t1 - where(ok, t0, t1)), t1)


def update_running(d, sig, t, prm, t_ss):
    """Fold the signals at t into the running metrics (marv_jax.model.metrics.update_running)."""
    active = d[D_ALIVE] != 0.0
    roll0, final = prm[P_ROLL0], prm[P_FINAL]
    delta = final - roll0
    sgn = where(delta >= 0, 1.0, -1.0)
    roll = sig[S_ROLL]
    t_cmd = d[D_TCMD]
    after = active & (t >= t_cmd)
    err = roll - final
    progress = sgn * (roll - roll0)
    band = SETTLING_BAND * fabs(delta)
    out_band = fabs(err) > band
    in_ss = after & (t >= t_ss)
    t0, roll_prev = d[D_PREV_T], d[D_PREV_ROLL]
    p0 = sgn * (roll_prev - roll0)
    e0 = roll_prev - final
    prev_out = logical_not(isinf(t0)) & (fabs(e0) > band)
    low, high = RISE_LOW * fabs(delta), RISE_HIGH * fabs(delta)
    t_low = maximum(crossing(t0, p0, t, progress, low), t_cmd)
    t_high = maximum(crossing(t0, p0, t, progress, high), t_cmd)
    t_exit = maximum(crossing(t0, e0, t, err, where(e0 >= 0, 1.0, -1.0) * band), t_cmd)
    d[D_MAX_DEV] = where(after, maximum(d[D_MAX_DEV], sgn * err), d[D_MAX_DEV])
    d[D_T_RISE_LOW] = where(after & (progress >= low) & isinf(d[D_T_RISE_LOW]), t_low,
                            d[D_T_RISE_LOW])
    d[D_T_RISE_HIGH] = where(after & (progress >= high) & isinf(d[D_T_RISE_HIGH]), t_high,
                             d[D_T_RISE_HIGH])
    d[D_T_LAST_OUT] = where(after & out_band, t,
                            where(after & prev_out, t_exit, d[D_T_LAST_OUT]))
    d[D_LAST_OUT] = where(after, where(out_band, 1.0, 0.0), d[D_LAST_OUT])
    d[D_SS_SUM] = where(in_ss, d[D_SS_SUM] + fabs(err), d[D_SS_SUM])
    d[D_SS_COUNT] = where(in_ss, d[D_SS_COUNT] + 1.0, d[D_SS_COUNT])
    d[D_LAST_ERR] = where(after, err, d[D_LAST_ERR])
    d[D_MAX_TRACK] = where(after, maximum(d[D_MAX_TRACK], fabs(roll - sig[S_ROLL_REF])),
                           d[D_MAX_TRACK])
    d[D_PEAK_MASS] = where(active, maximum(d[D_PEAK_MASS], fabs(sig[S_MASS_Z])), d[D_PEAK_MASS])
    d[D_PEAK_RATE] = where(active, maximum(d[D_PEAK_RATE], fabs(sig[S_MASS_VZ])), d[D_PEAK_RATE])
    d[D_SAT] = where(active, d[D_SAT] + sig[S_AT_POS], d[D_SAT])
    d[D_RATE] = where(active, d[D_RATE] + sig[S_AT_RATE], d[D_RATE])
    d[D_MAX_ALPHA] = where(active, maximum(d[D_MAX_ALPHA], fabs(sig[S_ALPHA])), d[D_MAX_ALPHA])
    d[D_MAX_BETA] = where(active, maximum(d[D_MAX_BETA], fabs(sig[S_BETA])), d[D_MAX_BETA])
    d[D_MAX_Q] = where(active, maximum(d[D_MAX_Q], sig[S_Q]), d[D_MAX_Q])
    d[D_MIN_ALT] = where(active, minimum(d[D_MIN_ALT], sig[S_ALT]), d[D_MIN_ALT])
    d[D_PREV_T] = where(active, t, d[D_PREV_T])
    d[D_PREV_ROLL] = where(active, roll, d[D_PREV_ROLL])
    d[D_PREV_Q] = where(active, sig[S_Q], d[D_PREV_Q])


def post(x, xn, sig, d, t, dt, prm, t_ss):
    """marv_jax.model.simulate.post_step: metrics at t, the q-trigger latch, failure checks, freeze.

    ``xn`` is x(t + dt) from RK4; on return ``x`` holds the (possibly frozen) new state.
    """
    t_fire = crossing(d[D_PREV_T], d[D_PREV_Q], t, sig[S_Q], prm[P_TRIGQ])  # before the update
    update_running(d, sig, t, prm, t_ss)
    alive = d[D_ALIVE] != 0.0
    t_next = t + dt
    fired = sig[S_Q] >= prm[P_TRIGQ]
    d[D_TCMD] = where(isinf(d[D_TCMD]) & fired & alive, t_fire, d[D_TCMD])
    nonfinite = logical_not(all_finite(xn))
    singular = fabs(cos(xn[6])) < SINGULAR_COS
    ground = xn[1] < 0.0
    stroke = fabs(xn[13]) > prm[P_RSTOP]
    code = where(nonfinite, STATUS_NONFINITE,
                 where(singular, STATUS_SINGULAR,
                       where(ground, STATUS_GROUND, where(stroke, STATUS_STROKE, 0))))
    fatal = nonfinite | singular | ground
    first = (d[D_STATUS] == 0.0) & (code != 0) & alive
    d[D_STATUS] = where(first, code * 1.0, d[D_STATUS])
    d[D_STATUS_T] = where(first, t_next, d[D_STATUS_T])
    alive = alive & logical_not(fatal)
    d[D_ALIVE] = where(alive, 1.0, 0.0)
    for i in range(NX):
        x[i] = where(alive, xn[i], x[i])


# --- host-side set-up and finish (NumPy, vectorised over samples) ---------------------------------

def initial_state(prm_rows, ini):
    """x(0) of every sample (marv_jax.model.simulate.initial_state with ``trim``), shape (NX, N)."""
    n = prm_rows.shape[1]
    one = np.ones(n)
    alpha = -prm_rows[P_MZ0] / prm_rows[P_MZA] + ini["alpha_offset_rad"]
    roll = prm_rows[P_ROLL0]
    u_z = -np.sin(alpha) * np.sin(roll)
    u_y = -np.sin(alpha) * np.cos(roll)
    u_x = np.cos(alpha)
    fp, hd = ini["flight_path_rad"], ini["heading_rad"]
    cth, sth = np.cos(fp), np.sin(fp)
    yaw_rel = np.arcsin(np.clip(u_z / cth, -1.0, 1.0))
    pitch = np.arctan2(sth, np.cos(yaw_rel) * cth) - np.arctan2(u_y, u_x)
    v = ini["speed_mps"]
    rows = [ini["x_m"] * one, ini["alt_m"] * one, ini["z_m"] * one,
            v * cth * np.cos(hd) * one, v * sth * one, -v * cth * np.sin(hd) * one,
            pitch, hd + yaw_rel, roll,
            ini["wx_radps"] * one, ini["wy_radps"] * one, ini["wz_radps"] * one,
            ini["mass_y_m"] * one, ini["mass_z_m"] * one, ini["mass_vy_mps"] * one,
            ini["mass_vz_mps"] * one, roll, 0.0 * one, roll, 0.0 * one]
    return np.array([np.broadcast_to(r, (n,)) for r in rows], dtype=float)


def initial_discrete(n):
    d = np.zeros((ND, n))
    d[D_TCMD] = np.inf
    d[D_ALIVE] = 1.0
    d[D_STATUS_T] = np.nan
    d[D_MAX_DEV] = -np.inf
    d[D_T_RISE_LOW] = np.inf
    d[D_T_RISE_HIGH] = np.inf
    d[D_T_LAST_OUT] = -np.inf
    d[D_MIN_ALT] = np.inf
    d[D_PREV_T] = -np.inf
    return d


def finalize(d, prm_rows, dt, t_end):
    """marv_jax.model.metrics.finalize (closed loop) on the final carry, (ND, N) → (metrics,
    status)."""
    roll0, final = prm_rows[P_ROLL0], prm_rows[P_FINAL]
    delta = np.abs(final - roll0)
    safe_delta = np.where(delta > 0, delta, np.nan)
    with np.errstate(invalid="ignore"):
        overshoot = np.where(np.isfinite(d[D_MAX_DEV]), np.maximum(0.0, d[D_MAX_DEV]), np.nan)
        triggered = np.isfinite(d[D_TCMD])
        settled = triggered & (d[D_LAST_OUT] == 0.0)
        settling = np.where(np.isfinite(d[D_T_LAST_OUT]), d[D_T_LAST_OUT] - d[D_TCMD], 0.0)
        settling = np.where(settled, settling, np.nan)
        rise = np.where(np.isfinite(d[D_T_RISE_HIGH]) & np.isfinite(d[D_T_RISE_LOW]),
                        d[D_T_RISE_HIGH] - d[D_T_RISE_LOW], np.nan)
        status = d[D_STATUS].astype(int)
        status_t = d[D_STATUS_T].copy()
        ok = status == 0
        status_t = np.where(ok & ~triggered, t_end, status_t)
        status = np.where(ok & ~triggered, STATUS_TRIGGER_NOT_REACHED, status)
        ok = status == 0
        status_t = np.where(ok & ~settled, t_end, status_t)
        status = np.where(ok & ~settled, STATUS_NOT_SETTLED, status)
        deg = 180.0 / np.pi
        ss = np.where(d[D_SS_COUNT] > 0, d[D_SS_SUM] / np.where(d[D_SS_COUNT] > 0,
                                                                  d[D_SS_COUNT], 1.0), np.nan)
        metrics = {
            "overshoot_deg": overshoot * deg,
            "overshoot_pct": 100.0 * overshoot / safe_delta,
            "rise_time_s": rise,
            "settling_time_s": settling,
            "steady_state_error_deg": ss * deg,
            "final_error_deg": np.where(triggered, d[D_LAST_ERR], np.nan) * deg,
            "max_tracking_error_deg": d[D_MAX_TRACK] * deg,
            "peak_mass_offset_m": d[D_PEAK_MASS],
            "peak_mass_rate_mps": d[D_PEAK_RATE],
            "saturation_time_s": d[D_SAT] * dt,
            "rate_limit_time_s": d[D_RATE] * dt,
            "max_alpha_deg": d[D_MAX_ALPHA] * deg,
            "max_beta_deg": d[D_MAX_BETA] * deg,
            "max_q_pa": d[D_MAX_Q],
            "min_alt_m": d[D_MIN_ALT],
            "command_time_s": np.where(triggered, d[D_TCMD], np.nan),
            "status_time_s": np.where(status == 0, np.nan, status_t),
        }
    return metrics, status
