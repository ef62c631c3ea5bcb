"""sin, cos, tan and atan2 as element-wise polynomials that XLA:CPU vectorises.

XLA:CPU lowers ``jnp.sin``/``jnp.cos``/``jnp.arctan2`` to scalar calls into libm, one element at
a time: in the campaign kernel they took 44–46 % of the CPU time (``perf record`` on the
benchmark scenario). The same functions written as a range reduction plus a polynomial
are plain multiply–add chains, which the loop vectoriser turns into AVX-512/AVX2 code like the
rest of a fusion. β = asin(v_z/|v|) is computed as atan2(v_z, |v_xy|), the same angle.

float64: fdlibm's kernels (``k_sin.c``, ``k_cos.c``, ``s_atan.c``) after a three-part
Cody–Waite reduction by π/2 — within 1–2 ulp of libm for |x| < 2²⁰·π/2 (the tests measure it);
beyond that the reduction loses bits (angles that large only occur in a diverged run).
float32: Cephes' ``sinf``/``cosf``/``atanf`` polynomials (≤ 2 ulp). The precision is chosen by
the operand's dtype, a static property. Gradients come from JAX's autodiff of the same
polynomials (the reduction's rounding has derivative 0): within a few ulp of cos x, −sin x and
(x dy − y dx)/(x² + y²), measured in the tests. A ``custom_jvp`` would give the exact
derivative, but under ``vmap`` JAX traces each call's JVP rule as well: 320 calls in the step
took 9 s of the kernel's compile time, against 10 s allowed for the whole kernel.

Differences from libm: signed zeros are not kept (sin(−0) = +0, atan2(−0, x<0) = +π) and
atan2(±∞, ±∞) is NaN; float32 sin/cos lose accuracy beyond |x| ≈ 8192 (Cephes' range).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

# fdlibm e_rem_pio2.c: 2/π and π/2 split in 33-bit parts (fn·PIO2_k is exact for |fn| < 2²⁰).
_INVPIO2 = 6.36619772367581382433e-01
_PIO2 = (1.57079632673412561417e+00, 6.07710050630396597660e-11, 2.02226624879595063154e-21)
# fdlibm k_sin.c / k_cos.c on [−π/4, π/4].
_S = (-1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04,
      2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10)
_C = (4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05,
      -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11)
# Cephes sinf.c (π/2 in three parts exact in float32) and its polynomials.
_PIO2_F32 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)
_S_F32 = (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4)
_C_F32 = (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5)
# fdlibm s_atan.c: atan(0.5), atan(1), atan(1.5), atan(∞) as hi + lo, and the polynomial.
_ATAN_HI = (4.63647609000806093515e-01, 7.85398163397448278999e-01,
            9.82793723247329054082e-01, 1.57079632679489655800e+00)
_ATAN_LO = (2.26987774529616870924e-17, 3.06161699786838301793e-17,
            1.39033110312309984516e-17, 6.12323399573676603587e-17)
_AT = (3.33333333333329318027e-01, -1.99999999998764832476e-01, 1.42857142725034663711e-01,
       -1.11111104054623557880e-01, 9.09088713343650656196e-02, -7.69187620504482999495e-02,
       6.66107313738753120669e-02, -5.83357013379057348645e-02, 4.97687799461593236017e-02,
       -3.65315727442169155270e-02, 1.62858201153657823623e-02)
_PI_HI, _PI_LO = 3.1415926535897931160e+00, 1.2246467991473531772e-16
# Cephes atanf.c polynomial on [−tan(π/8), tan(π/8)].
_AT_F32 = (-3.33329491539e-1, 1.99777106478e-1, -1.38776856032e-1, 8.05374449538e-2)


def _is_f32(x) -> bool:
    return jnp.result_type(x) == jnp.float32


def _horner(z, coeffs):
    """c0 + z (c1 + z (c2 + …)), the coefficients in increasing order."""
    acc = coeffs[-1]
    for c in coeffs[-2::-1]:
        acc = c + z * acc
    return acc


def _reduce(x):
    """x = fn·π/2 + r with |r| ≤ π/4 (Cody–Waite) → (r, quadrant fn mod 4 as a float)."""
    if _is_f32(x):
        inv, parts = np.float32(2.0 / np.pi), _PIO2_F32
    else:
        inv, parts = _INVPIO2, _PIO2
    fn = jnp.round(x * inv)
    r = x
    for part in parts:
        r = r - fn * part
    quadrant = fn - 4.0 * jnp.floor(0.25 * fn)
    return r, quadrant


def _kernels(r):
    """(sin r, cos r) for |r| ≤ π/4: fdlibm k_sin/k_cos (float64), Cephes (float32)."""
    z = r * r
    if _is_f32(r):
        s = r + r * z * _horner(z, _S_F32)
        c = 1.0 - 0.5 * z + z * z * _horner(z, _C_F32)
        return s, c
    w = z * z
    poly_s = _S[1] + z * (_S[2] + z * _S[3]) + z * w * (_S[4] + z * _S[5])
    s = r + z * r * (_S[0] + z * poly_s)
    poly_c = z * (_C[0] + z * (_C[1] + z * _C[2])) + w * w * (_C[3] + z * (_C[4] + z * _C[5]))
    hz = 0.5 * z
    one_minus = 1.0 - hz
    c = one_minus + (((1.0 - one_minus) - hz) + z * poly_c)
    return s, c


def materialize(v):
    """v, bit for bit (v / 1 for every finite v, NaN stays NaN), computed once per element.

    XLA:CPU copies cheap element-wise producers into every consumer fusion; a polynomial with
    many consumers (sin ϑ feeds nine DCM entries) would then be evaluated once per consumer. A
    divide counts as expensive, so XLA materialises its result instead, as it did for the libm
    calls. The divisor is built from ``v`` so that it is not a constant XLA could fold (``v − v``
    is not simplified for floats: it is NaN for ±∞). Measured in the campaign kernel: with the
    polynomials but without this, the step was 2× slower than with libm; with it, 1.5–1.75×
    faster (benchmarks/RESULTS.md).
    """
    return v / ((v - v) + 1.0)


def sincos(x):
    """(sin x, cos x) from one reduction, element-wise; x any shape, rad."""
    r, quadrant = _reduce(x)
    s, c = _kernels(r)
    s, c, quadrant = materialize(s), materialize(c), materialize(quadrant)
    odd = (quadrant == 1.0) | (quadrant == 3.0)
    sin_base, cos_base = jnp.where(odd, c, s), jnp.where(odd, s, c)
    sin_x = jnp.where(quadrant >= 2.0, -sin_base, sin_base)
    cos_x = jnp.where((quadrant == 1.0) | (quadrant == 2.0), -cos_base, cos_base)
    return sin_x, cos_x


def sin(x):
    """sin x, element-wise; x any shape, rad (float64 or float32)."""
    return sincos(x)[0]


def cos(x):
    """cos x, element-wise; x any shape, rad (float64 or float32)."""
    return sincos(x)[1]


def tan(x):
    """tan x = sin x / cos x (one shared reduction), element-wise, rad."""
    s, c = sincos(x)
    return s / c


def _atan_nonneg(t):
    """atan t for t ≥ 0 (or +∞, NaN): fdlibm s_atan.c (float64), Cephes atanf.c (float32)."""
    if _is_f32(t):
        big, mid = t > 2.414213562373095, t > 0.4142135623730950
        u = jnp.where(big, -1.0 / t, jnp.where(mid, (t - 1.0) / (t + 1.0), t))
        base = jnp.where(big, np.float32(np.pi / 2), jnp.where(mid, np.float32(np.pi / 4), 0.0))
        z = u * u
        return base + (u + u * z * _horner(z, _AT_F32))
    # fdlibm's five ranges, each (a t − b)/(c + d t) with its atan(hi + lo) offset.
    r0, r1, r2, r3 = t >= 0.4375, t >= 0.6875, t >= 1.1875, t >= 2.4375

    def pick(v_small, v0, v1, v2, v3):
        return jnp.where(r3, v3, jnp.where(r2, v2, jnp.where(r1, v1, jnp.where(r0, v0, v_small))))

    a, b = pick(1.0, 2.0, 1.0, 1.0, 0.0), pick(0.0, 1.0, 1.0, 1.5, 1.0)
    num = jnp.where(r3, -1.0, a * t - b)  # range 3 is −1/t, also at t = +∞
    den = jnp.where(r3, t, a + b * t)
    u = num / den
    hi, lo = pick(0.0, *_ATAN_HI), pick(0.0, *_ATAN_LO)
    z = u * u
    w = z * z
    s1 = z * _horner(w, _AT[0::2])
    s2 = w * _horner(w, _AT[1::2])
    return hi - ((u * (s1 + s2) - lo) - u)


def atan2(y, x):
    """The angle of (x, y), in (−π, π], element-wise (as ``jnp.arctan2``); y, x same shape."""
    z = _atan_nonneg(jnp.abs(y / x))
    if _is_f32(z):
        z = jnp.where(x < 0.0, np.float32(np.pi) - z, z)
    else:
        z = jnp.where(x < 0.0, _PI_HI - (z - _PI_LO), z)
    z = jnp.where((y == 0.0) & (x == 0.0), 0.0, z)
    return materialize(jnp.where(y < 0.0, -z, z))

