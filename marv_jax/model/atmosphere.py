"""Environment: gravity, the U.S. Standard Atmosphere 1976 with a density factor, the Table 1
wind envelope (docs/model.md §3). The wind profiles, gusts and turbulence built on the envelope
live in :mod:`marv_jax.model.wind`.

All functions are pure and jittable; altitude is geometric, in metres.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

# The parameter types live in marv_jax.model.types.
from marv_jax.model.types import Atmosphere

G0_MPS2 = 9.80665
EARTH_RADIUS_M = 6_371_000.0  # gravity model radius R_E (docs/model.md §3)

# U.S. Standard Atmosphere 1976, geopotential layers to 84.852 km (= 86 km geometric).
_R0_GEOPOTENTIAL_M = 6_356_766.0  # the standard's effective Earth radius for geopotential height
_R_AIR = 8.31432 / 0.0289644  # J/(kg K): R* / M0 of the standard
_GAMMA_AIR = 1.4
_LAYER_BASE_M = np.array([0.0, 11_000.0, 20_000.0, 32_000.0, 47_000.0, 51_000.0, 71_000.0,
                          84_852.0])
_LAYER_LAPSE_KPM = np.array([-6.5e-3, 0.0, 1.0e-3, 2.8e-3, 0.0, -2.8e-3, -2.0e-3, 0.0])


def _layer_bases() -> tuple[np.ndarray, np.ndarray]:
    """Base temperature (K) and pressure (Pa) of each layer, integrated from sea level."""
    t = [288.15]
    p = [101_325.0]
    for i in range(len(_LAYER_BASE_M) - 1):
        dh = _LAYER_BASE_M[i + 1] - _LAYER_BASE_M[i]
        lapse = _LAYER_LAPSE_KPM[i]
        t_top = t[i] + lapse * dh
        if lapse == 0.0:
            p_top = p[i] * np.exp(-G0_MPS2 * dh / (_R_AIR * t[i]))
        else:
            p_top = p[i] * (t_top / t[i]) ** (-G0_MPS2 / (_R_AIR * lapse))
        t.append(t_top)
        p.append(p_top)
    return np.array(t), np.array(p)


_LAYER_T_K, _LAYER_P_PA = _layer_bases()

# Paper Table 1: wind envelope with 99 % probability.
WIND_TABLE_ALT_M = np.array([1, 3, 5, 7, 9, 11, 12, 13, 14, 15, 20, 30, 40, 50, 80]) * 1000.0
WIND_TABLE_SPEED_MPS = np.array([28, 38, 56, 68, 88, 88, 92, 88, 88, 70, 41, 60, 90, 120, 120],
                                dtype=float)


def _interval(breaks: np.ndarray, x):
    """Index i ∈ [0, len(breaks) − 2] of the interval [breaks[i], breaks[i+1]) holding x, the
    first and last intervals extended to ±∞ (int32). Counted with one compare per breakpoint:
    the compares fuse into the caller's element-wise loop, where ``jnp.searchsorted`` would be
    a while loop of its own (and a gather per table) inside every RK4 stage."""
    count = jnp.zeros(jnp.shape(x), jnp.int32)
    for b in breaks[1:-1]:
        count = count + (x >= b).astype(jnp.int32)
    return count


def _select(idx, table: np.ndarray, dtype):
    """table[idx] for a small constant table as a chain of selects (no gather)."""
    out = jnp.full(jnp.shape(idx), table[0], dtype=dtype)
    for k in range(1, len(table)):
        out = jnp.where(idx == k, table[k], out)
    return out


def gravity_mps2(alt_m):
    """g(h) = g0 (R_E/(R_E+h))² (docs/model.md §3), m/s², positive magnitude along −y_g."""
    return G0_MPS2 * (EARTH_RADIUS_M / (EARTH_RADIUS_M + alt_m)) ** 2


def us76(alt_m):
    """U.S. Standard Atmosphere 1976 at geometric altitude ``alt_m`` (scalar or array).

    Returns (density kg/m³, temperature K, pressure Pa, speed of sound m/s).

    Range: the standard's geopotential layers from 0 to 84.852 km geopotential (86 km geometric).
    Above it the temperature is held at its 86 km value (186.9 K) and the pressure decays
    isothermally, so density stays positive, continuous and decreasing; below sea level the first
    layer is extrapolated. Both extensions are ours, not part of the standard.
    """
    h = jnp.asarray(alt_m)
    dtype = jnp.result_type(h, float)
    hgp = _R0_GEOPOTENTIAL_M * h / (_R0_GEOPOTENTIAL_M + h)  # geopotential altitude
    idx = _interval(np.append(_LAYER_BASE_M, np.inf), hgp)  # layer k: base_k ≤ h_gp < base_k+1
    base = _select(idx, _LAYER_BASE_M, dtype)
    lapse = _select(idx, _LAYER_LAPSE_KPM, dtype)
    t_base = _select(idx, _LAYER_T_K, dtype)
    p_base = _select(idx, _LAYER_P_PA, dtype)
    dh = hgp - base
    temp = t_base + lapse * dh
    isothermal = lapse == 0.0
    safe_lapse = jnp.where(isothermal, 1.0, lapse)
    # Gradient (power-law) and isothermal (exponential) layers as one log-pressure expression.
    log_ratio = jnp.where(
        isothermal,
        -G0_MPS2 * dh / (_R_AIR * t_base),
        (-G0_MPS2 / (_R_AIR * safe_lapse)) * jnp.log(temp / t_base),
    )
    pressure = p_base * jnp.exp(log_ratio)
    density = pressure / (_R_AIR * temp)
    sound = jnp.sqrt(_GAMMA_AIR * _R_AIR * temp)
    return density, temp, pressure, sound


def density_kgpm3(p: Atmosphere, rho_std):
    """Dispersed density ρ = k_ρ ρ_std (docs/model.md §3)."""
    return p.density_factor * rho_std


def wind_speed_envelope_mps(alt_m):
    """W(h): paper Table 1 interpolated linearly in altitude, end values held, m/s (§3).

    The formula of ``jnp.interp``, with the interval found by :func:`_interval`.
    """
    h = jnp.asarray(alt_m)
    dtype = jnp.result_type(h, float)
    xp, fp = WIND_TABLE_ALT_M, WIND_TABLE_SPEED_MPS
    i = _interval(xp, h)
    x0, x1 = _select(i, xp, dtype), _select(i + 1, xp, dtype)
    f0, f1 = _select(i, fp, dtype), _select(i + 1, fp, dtype)
    w = f0 + ((h - x0) / (x1 - x0)) * (f1 - f0)
    return jnp.where(h <= xp[0], fp[0], jnp.where(h >= xp[-1], fp[-1], w))

