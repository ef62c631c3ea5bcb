"""The air the vehicle flies through: wind profiles, discrete gusts, Dryden turbulence, and the
sample's random realisation of them (docs/model.md §3, §3b–3d).

Everything here is written for one vehicle and is jittable. The random parts of a sample (the
layered wind and density profiles, the turbulence's initial state and its white noise) are drawn
from the sample's own key ``fold_in(key(seed), sample_id)`` with one stream id per effect
(:data:`STREAM`), so a sample's air depends on (seed, sample id) only — never on the chunk, the
batch or the device that computes it. The turbulence noise is counter based: tick k of the fixed
noise grid (period ``Turbulence.tick_s``, a whole number of integration steps) draws from
``fold_in(stream key, k)``, so changing the step size changes the integration error, not the
realisation.

Layout of the total wind (ground axes, m/s): ``w = w_profile(h) + w_gust(s) + C_fp^g w_turb``,
with the turbulence in the flight-path axes of the air velocity relative to ``w_profile +
w_gust`` (u along it, v horizontal to the right, w = u × v: down in the vertical plane).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from marv_jax.model.atmosphere import _interval, _select, wind_speed_envelope_mps

# The parameter types live in marv_jax.model.types.
from marv_jax.model.types import (
    FT_M,
    Atmosphere,
    DensityModel,
    Draws,
    Gust,
    GustOnset,
    GustShape,
    Turbulence,
    TurbulenceIntensity,
    Wind,
    WindModel,
)
from marv_jax.numerics import trig

# Stream ids folded into a sample's key, one per random effect. The ``mc`` sampler folds the
# dispersion index d (< 2³¹) into the same key; these ids are ≥ 2³¹ so the streams never meet.
STREAM = {"wind_speed": 2**31, "wind_direction": 2**31 + 1, "density": 2**31 + 2,
          "turbulence_initial": 2**31 + 3, "turbulence_noise": 2**31 + 4,
          "sensor_noise": 2**31 + 5, "ins_noise": 2**31 + 6, "ins_initial": 2**31 + 7}

# Knot grid of the layered profiles: 1 km … 80 km (the ends of Table 1) at ``knot_spacing_m``.
KNOT_LOW_M, KNOT_HIGH_M = 1_000.0, 80_000.0

# MIL-HDBK-1797 (and MIL-F-8785C Fig. 7) high-altitude turbulence intensity σ_u = σ_v = σ_w,
# ft/s, against altitude, ft, for the probabilities of exceedance named in TurbulenceIntensity.
# The table ends at 80 000 ft (24.4 km); above it the 80 000 ft value is held (ours: the standard
# says nothing there): light and moderate are 0, severe 5.1 ft/s ≈ 1.55 m/s.
SIGMA_TABLE_ALT_M = np.array([500, 1750, 3750, 7500, 15000, 25000, 35000, 45000, 55000, 65000,
                              75000, 80000], dtype=float) * FT_M
SIGMA_TABLE_MPS = {
    TurbulenceIntensity.LIGHT: np.array(
        [6.6, 6.9, 7.4, 6.7, 4.6, 2.7, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0]) * FT_M,
    TurbulenceIntensity.MODERATE: np.array(
        [8.6, 9.6, 10.6, 10.1, 8.0, 6.6, 5.0, 4.2, 2.7, 0.0, 0.0, 0.0]) * FT_M,
    TurbulenceIntensity.SEVERE: np.array(
        [15.6, 17.6, 23.0, 23.6, 22.1, 20.0, 16.0, 15.1, 12.1, 7.9, 6.2, 5.1]) * FT_M,
}
_SQRT3 = math.sqrt(3.0)
_MIN_SPEED_MPS = 1.0  # τ = L/V guard (a vehicle at rest has no turbulence time scale)


def knot_altitudes_m(spacing_m: float) -> np.ndarray:
    """Knots of the layered profiles, m: 1 km … 80 km every ``spacing_m`` (host constant)."""
    n = int(round((KNOT_HIGH_M - KNOT_LOW_M) / spacing_m)) + 1
    return KNOT_LOW_M + spacing_m * np.arange(n)


def sample_key(key_data):
    """The JAX key of a sample from its raw key data (uint32 (2,))."""
    return jax.random.wrap_key_data(jnp.asarray(key_data, jnp.uint32))


def stream_key(key_data, stream: str):
    """The key of one random effect of a sample (:data:`STREAM`)."""
    return jax.random.fold_in(sample_key(key_data), STREAM[stream])


def gauss_markov(key, n: int, rho, dtype, eps=None):
    """A first-order Gauss–Markov sequence of n standard normals with lag-one correlation ρ:
    z₀ ~ N(0, 1), z_{i+1} = ρ z_i + √(1 − ρ²) ε_{i+1} (docs/model.md §3b). Shape (n,).
    The ε (n,) are ``jax.random.normal(key, (n,))``, or ``eps`` when given (``key`` unused)."""
    if eps is None:
        eps = jax.random.normal(key, (n,), dtype)
    else:
        eps = jnp.asarray(eps, dtype)
    gain = jnp.sqrt(1.0 - rho**2)

    def step(z, e):
        z = rho * z + gain * e
        return z, z

    _, rest = lax.scan(step, eps[0], eps[1:])
    return jnp.concatenate([eps[:1], rest])


def n_knots(wind: Wind | float) -> int:
    """Number of knots of the layered profiles (a ``Wind`` or its knot spacing, m)."""
    spacing = wind if isinstance(wind, (int, float)) else wind.knot_spacing_m
    return len(knot_altitudes_m(spacing))


def draw(wind: Wind, atm: Atmosphere, key_data, dtype, normals: Draws | None = None) -> Draws:
    """The sample's layered wind and density knots (docs/model.md §3b).

    ``normals`` (a ``Draws`` with ``normals`` set, see :class:`Draws`): the standard normals ε
    of the three Gauss–Markov sequences (wind speed, wind direction, density; n knots each) in
    place of the key's, whose ε are :func:`draw_normals`' — the same knots, bit for bit, when
    they are equal."""
    out = Draws(np.zeros((0, 2), dtype), np.zeros((0,), dtype))
    given = normals is not None
    if wind.model == WindModel.LAYERED:  # (drawn even with the wind switched off: unused then)
        h = knot_altitudes_m(wind.knot_spacing_m)
        rho = jnp.exp(-wind.knot_spacing_m / wind.correlation_length_m)
        z_speed = gauss_markov(stream_key(key_data, "wind_speed"), len(h), rho, dtype,
                               normals.wind_knots_mps[:, 0] if given else None)
        z_dir = gauss_markov(stream_key(key_data, "wind_direction"), len(h), rho, dtype,
                             normals.wind_knots_mps[:, 1] if given else None)
        speed = wind.scale * jax.scipy.special.ndtr(z_speed) * wind_speed_envelope_mps(
            jnp.asarray(h, dtype))
        chi = wind.azimuth_rad + wind.direction_std_rad * z_dir
        s, c = jnp.sin(chi), jnp.cos(chi)
        out = dataclasses.replace(out, wind_knots_mps=jnp.stack([speed * c, speed * s], -1))
    if atm.model == DensityModel.LAYERED:
        h = knot_altitudes_m(wind.knot_spacing_m)  # the density shares the wind's knot grid
        rho = jnp.exp(-wind.knot_spacing_m / atm.correlation_length_m)
        z = gauss_markov(stream_key(key_data, "density"), len(h), rho, dtype,
                         normals.log_density_knots if given else None)
        out = dataclasses.replace(out, log_density_knots=atm.layered_std * z)
    return out


def draw_normals(wind: Wind, atm: Atmosphere, key_data, dtype) -> Draws:
    """The standard normals ε the key gives :func:`draw` (a ``Draws`` with ``normals`` set:
    (n, 2) wind speed and direction, (n,) density; (0, …) for a profile that is not layered)."""
    ws = wd = dn = jnp.zeros((0,), dtype)
    if wind.model == WindModel.LAYERED:
        n = n_knots(wind)
        ws = jax.random.normal(stream_key(key_data, "wind_speed"), (n,), dtype)
        wd = jax.random.normal(stream_key(key_data, "wind_direction"), (n,), dtype)
    if atm.model == DensityModel.LAYERED:
        dn = jax.random.normal(stream_key(key_data, "density"), (n_knots(wind),), dtype)
    return Draws(jnp.stack([ws, wd], -1), dn, normals=True)


def _knot_interp(spacing_m: float, table, alt_m):
    """Linear interpolation of knot values ``table`` (n, …) at ``alt_m`` on the uniform grid of
    :func:`knot_altitudes_m`, end values held. O(1): the interval is computed, not searched."""
    n = table.shape[0]
    pos = jnp.clip((alt_m - KNOT_LOW_M) / spacing_m, 0.0, n - 1.0)
    i = jnp.minimum(jnp.floor(pos), n - 2.0)
    frac = pos - i
    i = i.astype(jnp.int32)
    lo = jnp.take(table, i, axis=0)
    hi = jnp.take(table, i + 1, axis=0)
    return lo + frac * (hi - lo)


def profile_wind_g(w: Wind, draws: Draws, alt_m):
    """The wind profile at ``alt_m`` in ground axes, m/s, shape (3,) (docs/model.md §3, §3b).

    Layered profiles interpolate the horizontal *components* linearly between knots (which
    keeps |w| ≤ the envelope between knots too).
    """
    if w.model == WindModel.LAYERED:
        wx, wz = _knot_interp(w.knot_spacing_m, draws.wind_knots_mps, alt_m)
        return jnp.stack([wx, jnp.zeros_like(wx), wz])
    speed = w.scale * wind_speed_envelope_mps(alt_m)
    s, c = trig.sincos(w.azimuth_rad)
    return jnp.stack([speed * c, jnp.zeros_like(speed), speed * s])


def layered_density_scale(spacing_m: float, draws: Draws, alt_m):
    """exp(σ_ρ z_ρ(h)): the layered density perturbation's factor at ``alt_m`` (§3b)."""
    return jnp.exp(_knot_interp(spacing_m, draws.log_density_knots, alt_m))


def gust_direction_g(g: Gust):
    """ê = (cos e cos a, sin e, cos e sin a) in ground axes (§3c)."""
    se, ce = trig.sincos(g.elevation_rad)
    sa, ca = trig.sincos(g.azimuth_rad)
    return jnp.stack([ce * ca, se, ce * sa])


def gust_speed_mps(g: Gust, dist_m):
    """The gust's speed after ``dist_m`` metres flown through the air since its onset (§3c):
    (A/2)(1 − cos(π s/d)) on 0 ≤ s ≤ 2d (pulse) or 0 ≤ s ≤ d then A (ramp); 0 before."""
    s = jnp.maximum(dist_m, 0.0)
    if g.shape == GustShape.RAMP:
        phase = jnp.minimum(s, g.length_m)
    else:
        phase = jnp.where(s <= 2.0 * g.length_m, s, 0.0)
    return 0.5 * g.amplitude_mps * (1.0 - trig.cos(jnp.pi * phase / g.length_m))


def flight_path_axes_g(v_air_g):
    """Columns (u, v, w) of the flight-path axes in ground axes, shape (3, 3) (§3d): u along
    ``v_air_g``, v horizontal and to the right of it (u × y_g, normalised), w = u × v."""
    speed = jnp.sqrt(jnp.sum(v_air_g**2))
    u = v_air_g / jnp.maximum(speed, _MIN_SPEED_MPS)
    lat = jnp.stack([-u[2], jnp.zeros_like(u[0]), u[0]])  # u × (0, 1, 0)
    lat = lat / jnp.maximum(jnp.sqrt(lat[0] ** 2 + lat[2] ** 2), 1e-12)
    down = jnp.cross(u, lat)
    return jnp.stack([u, lat, down], axis=-1)


def turbulence_sigma_mps(t: Turbulence, alt_m):
    """σ_u = σ_v = σ_w at ``alt_m``, m/s: ``scale`` × the intensity's σ(h) (§3d)."""
    if t.intensity == TurbulenceIntensity.CUSTOM:
        return t.scale * t.sigma_mps * jnp.ones_like(alt_m)
    table = SIGMA_TABLE_MPS[t.intensity]
    h = jnp.asarray(alt_m)
    dtype = jnp.result_type(h, float)
    xp = SIGMA_TABLE_ALT_M
    i = _interval(xp, h)
    x0, x1 = _select(i, xp, dtype), _select(i + 1, xp, dtype)
    f0, f1 = _select(i, table, dtype), _select(i + 1, table, dtype)
    sigma = f0 + ((h - x0) / (x1 - x0)) * (f1 - f0)
    sigma = jnp.where(h <= xp[0], table[0], jnp.where(h >= xp[-1], table[-1], sigma))
    return t.scale * sigma


def turbulence_on(t: Turbulence) -> bool:
    return t.intensity != TurbulenceIntensity.OFF


N_TURBULENCE_STATES = 5  # (u; v₁, v₂; w₁, w₂), each of unit stationary variance at the filter


def turbulence_initial_states(key_data, dtype):
    """Filter states drawn from their stationary distribution (unit-σ filters, §3d):
    u ~ N(0, 1); (x₁, x₂) of v and w ~ N(0, [[1, ½], [½, ½]])."""
    g = jax.random.normal(stream_key(key_data, "turbulence_initial"), (5,), dtype)
    return jnp.stack([g[0], g[1], 0.5 * (g[1] + g[2]), g[3], 0.5 * (g[3] + g[4])])


def turbulence_noise(key_data, tick, dtype):
    """The white-noise sample n_k ~ N(0, 1)³ of noise tick k (counter based, §3d)."""
    key = jax.random.fold_in(stream_key(key_data, "turbulence_noise"), tick)
    return jax.random.normal(key, (3,), dtype)


def turbulence_uvw(states):
    """Unit-σ turbulence (u, v, w) from the filter states: u = x_u,
    v = (x₂ + √3 (x₁ − x₂))/√2 (the numerator 1 + √3 τs of the Dryden v, w filters)."""
    c = 1.0 / math.sqrt(2.0)
    return jnp.stack([states[0],
                      c * (states[2] + _SQRT3 * (states[1] - states[2])),
                      c * (states[4] + _SQRT3 * (states[3] - states[4]))])


def turbulence_rates(t: Turbulence, states, noise, speed_mps):
    """d/dt of the unit-σ Dryden filter states, driven by the held noise ``noise`` (3,).

    With τ = L/V_a and white noise of unit intensity n(t) = n_k/√T_n: u: τẋ = −x + √(2τ) n
    (H = √(2τ)/(1 + τs)); v, w: τẋ₁ = −x₁ + √(2τ) n, τẋ₂ = x₁ − x₂, output of
    :func:`turbulence_uvw` (H = √τ (1 + √3τs)/(1 + τs)²). Each output has unit variance.
    """
    a = jnp.maximum(speed_mps, _MIN_SPEED_MPS) / t.length_m  # 1/τ
    drive = jnp.sqrt(2.0 * a / t.tick_s) * noise  # a · √(2τ) · n_k/√T_n
    return jnp.stack([
        -a * states[0] + drive[0],
        -a * states[1] + drive[1],
        a * (states[1] - states[2]),
        -a * states[3] + drive[2],
        a * (states[3] - states[4]),
    ])


def dryden_psd(omega_radps, sigma_mps, length_m, speed_mps, component: str):
    """The one-sided Dryden spectra in time (MIL-F-8785C form, §3d), (m/s)²/(rad/s):
    Φ_u(ω) = σ² (2L/(πV)) / (1 + (Lω/V)²), Φ_v,w(ω) = σ² (L/(πV)) (1 + 3(Lω/V)²)/(1 + (Lω/V)²)²;
    each integrates to σ² over ω ∈ [0, ∞). numpy, for checks."""
    x = length_m * np.asarray(omega_radps) / speed_mps
    if component == "u":
        return sigma_mps**2 * (2.0 * length_m / (np.pi * speed_mps)) / (1.0 + x**2)
    return sigma_mps**2 * (length_m / (np.pi * speed_mps)) * (1.0 + 3.0 * x**2) / (1.0 + x**2) ** 2


__all__ = ["WindModel", "GustShape", "GustOnset", "TurbulenceIntensity", "Wind",
           "Gust", "Turbulence", "Draws", "STREAM", "knot_altitudes_m", "n_knots", "draw",
           "draw_normals", "profile_wind_g",
           "layered_density_scale", "gust_direction_g", "gust_speed_mps", "flight_path_axes_g",
           "turbulence_sigma_mps", "turbulence_initial_states", "turbulence_noise",
           "turbulence_uvw", "turbulence_rates", "dryden_psd", "gauss_markov"]
