"""marv_jax.numerics.trig: the vectorisable sin/cos/tan/atan2 against NumPy (libm), in float64 and
float32.

Errors are measured in units in the last place (ulp) of the exact value's precision, against
NumPy in float64 (correctly rounded to within 1 ulp on glibc, so a bound of n ulp here means at
most n + 1 from the true value).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marv_jax.model import simulate, types
from marv_jax.numerics import trig

_F64_ULP = 2.0  # fdlibm kernels after a 3-part Cody–Waite reduction: 1 ulp measured (2 at 1e5)
_F32_ULP = 3.0  # Cephes sinf/cosf/atanf: 1.5 ulp measured (sin, cos), 2.7 ulp (atan2)
_F32_RANGE = 100.0  # float32 is checked on |x| ≤ 100 (Cephes' reduction holds to ≈ 8192)
_GRAD_RTOL = 1e-14  # autodiff of the polynomials vs cos, −sin, the atan2 partials: rounding
_N = 100_000

_sincos = jax.jit(lambda x: (trig.sin(x), trig.cos(x), trig.tan(x)))
_atan2 = jax.jit(trig.atan2)


def _ulp(got, ref, dtype) -> float:
    ref = np.asarray(ref, np.float64)
    spacing = np.spacing(np.abs(ref).astype(dtype)).astype(np.float64)
    spacing = np.maximum(spacing, np.finfo(dtype).smallest_normal)
    return float(np.max(np.abs(np.asarray(got, np.float64) - ref) / spacing))


@pytest.mark.parametrize("half_width", [np.pi / 4, 4.0, 100.0, 1e5])
def test_sin_cos_tan_float64_within_2_ulp(half_width):
    x = np.random.default_rng(0).uniform(-half_width, half_width, _N)
    s, c, t = _sincos(x)
    assert _ulp(s, np.sin(x), np.float64) <= _F64_ULP
    assert _ulp(c, np.cos(x), np.float64) <= _F64_ULP
    # tan = sin/cos: each within 2 ulp, then one rounding, relative to tan itself
    np.testing.assert_allclose(t, np.tan(x), rtol=4 * np.finfo(np.float64).eps)


def test_atan2_float64_all_quadrants_and_magnitudes():
    rng = np.random.default_rng(1)
    y = rng.standard_normal(_N) * np.exp(rng.uniform(-30, 30, _N))
    x = rng.standard_normal(_N) * np.exp(rng.uniform(-30, 30, _N))
    assert _ulp(_atan2(y, x), np.arctan2(y, x), np.float64) <= _F64_ULP


def test_float32_sin_cos_atan2():
    rng = np.random.default_rng(2)
    x = rng.uniform(-_F32_RANGE, _F32_RANGE, _N).astype(np.float32)
    y = (rng.standard_normal(_N) * np.exp(rng.uniform(-20, 20, _N))).astype(np.float32)
    with jax.enable_x64(False):
        s, c, _ = jax.jit(lambda v: (trig.sin(v), trig.cos(v), trig.tan(v)))(x)
        a = jax.jit(trig.atan2)(y, x)
    assert s.dtype == c.dtype == a.dtype == jnp.float32
    x64 = x.astype(np.float64)
    assert _ulp(s, np.sin(x64), np.float32) <= _F32_ULP
    assert _ulp(c, np.cos(x64), np.float32) <= _F32_ULP
    assert _ulp(a, np.arctan2(y.astype(np.float64), x64), np.float32) <= _F32_ULP


def test_special_values():
    nan, inf = np.nan, np.inf
    s, c, _ = _sincos(np.array([0.0, inf, -inf, nan]))
    np.testing.assert_array_equal(s, [0.0, nan, nan, nan])
    np.testing.assert_array_equal(c, [1.0, nan, nan, nan])
    y = np.array([0.0, 1.0, -1.0, 1.0, 0.0, 2.0, nan, 1.0])
    x = np.array([0.0, 0.0, 0.0, inf, -1.0, -inf, 1.0, nan])
    np.testing.assert_array_equal(
        _atan2(y, x), [0.0, np.pi / 2, -np.pi / 2, 0.0, np.pi, np.pi, nan, nan])


def test_gradients_are_the_derivatives():
    x = np.random.default_rng(3).uniform(-10, 10, 64)
    ds = jax.vmap(jax.grad(trig.sin))(x)
    dc = jax.vmap(jax.grad(trig.cos))(x)
    np.testing.assert_allclose(ds, np.cos(x), rtol=_GRAD_RTOL, atol=_GRAD_RTOL)
    np.testing.assert_allclose(dc, -np.sin(x), rtol=_GRAD_RTOL, atol=_GRAD_RTOL)
    y, xx = np.random.default_rng(4).standard_normal((2, 64))
    gy, gx = jax.vmap(jax.grad(trig.atan2, argnums=(0, 1)))(y, xx)
    r2 = xx**2 + y**2
    np.testing.assert_allclose(gy, xx / r2, rtol=_GRAD_RTOL * 10)
    np.testing.assert_allclose(gx, -y / r2, rtol=_GRAD_RTOL * 10)


def test_vector_field_calls_no_libm_trigonometry():
    """The reason the module exists: the compiled vector field has no sine/cosine/tan/atan2
    instruction left (each is a scalar libm call per element on XLA:CPU)."""
    p = types.Params()
    x = simulate.initial_state(p)
    d = simulate.initial_discrete(p)
    field = jax.jit(jax.vmap(lambda x_: simulate.vector_field(p, x_, 0.5, d)[0]))
    xb = jax.tree_util.tree_map(lambda a: jnp.stack([a] * 8), x)
    text = field.lower(xb).compile().as_text()
    for op in ("sine", "cosine", "tan", "atan2"):
        assert f" {op}(" not in text, op
