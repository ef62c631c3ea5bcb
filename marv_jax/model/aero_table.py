"""Tabulated aerodynamics (docs/model.md §4a): multilinear interpolation of the coefficients over
(Mach, α, β), clamped to the grid's edges; the trim of the table's pitching moment; and a table
sampled from the analytic model (the format's example, and the test's reference).

Every function is traceable and differentiable (``jax.grad`` and the TLC's linearisation go
through the interpolation: piecewise linear in the point, linear in the values). The grid's
sizes are the arrays' shapes (static); the cell a point falls in is found by ``searchsorted``.
"""

from __future__ import annotations

import dataclasses
import typing

import jax.numpy as jnp
import numpy as np

from marv_jax.model.types import TABLE_COEFFICIENTS, Aero, AeroModel, AeroTable
from marv_jax.numerics import trig

INDEX = {name: i for i, name in enumerate(TABLE_COEFFICIENTS)}


class Coefficients(typing.NamedTuple):
    """The coefficients at one flight condition (dimensionless scalars, docs/model.md §4a)."""

    cx: typing.Any
    cy: typing.Any
    cz: typing.Any
    mx: typing.Any
    my: typing.Any
    mz: typing.Any
    mx_wx: typing.Any
    mx_wy: typing.Any
    my_wy: typing.Any
    mz_wz: typing.Any
    my_betadot: typing.Any
    mz_alphadot: typing.Any


def _cell(axis, x):
    """(i, t): the cell [axis[i], axis[i+1]] that x (clamped to the axis's ends) lies in and
    its fraction t ∈ [0, 1]; axis (n,), n ≥ 2, strictly increasing."""
    n = axis.shape[0]
    xc = jnp.clip(x, axis[0], axis[n - 1])
    i = jnp.clip(jnp.searchsorted(axis, xc, side="right") - 1, 0, n - 2)
    lo, hi = axis[i], axis[i + 1]
    return i, (xc - lo) / (hi - lo)


def interpolate(axes, values, point):
    """Multilinear interpolation of ``values`` (..., n_1, …, n_d) on the grid ``axes`` (d arrays
    (n_k,), each strictly increasing, n_k ≥ 2) at ``point`` (d scalars), each coordinate clamped
    to its axis's range first (docs/model.md §4a): shape (...). Exact at the nodes and for a
    function linear in each coordinate; its derivative in a clamped coordinate is 0."""
    values = jnp.asarray(values)
    cells = [_cell(jnp.asarray(ax), x) for ax, x in zip(axes, point, strict=True)]
    d = len(cells)
    out = 0.0
    for corner in range(2**d):
        index = []
        weight = 1.0
        for k, (i, t) in enumerate(cells):
            up = (corner >> (d - 1 - k)) & 1
            index.append(i + up)
            weight = weight * (t if up else 1.0 - t)
        # each term materialised (trig.materialize): a product left for XLA to contract
        # into the sum (an FMA) is contracted in one program and not in another — the
        # sweep's and the history's, which then differed in their last bits
        out = out + trig.materialize(weight * values[(Ellipsis, *index)])
    return out


def raw_coefficients(table: AeroTable, mach, alpha_rad, beta_rad):
    """The table's coefficients (n_c,) at (M, α, β), before the factors and offsets."""
    return interpolate((table.mach, table.alpha_rad, table.beta_rad), table.values,
                       (mach, alpha_rad, beta_rad))


def coefficients(a: Aero, mach, alpha_rad, beta_rad) -> Coefficients:
    """c = k_c c_table(M, α, β) + δ_c for every coefficient (docs/model.md §4a)."""
    raw = raw_coefficients(a.table, mach, alpha_rad, beta_rad)
    return Coefficients(*(trig.materialize(getattr(a.table_factors, name) * raw[i])
                          + getattr(a.table_offsets, name)
                          for i, name in enumerate(TABLE_COEFFICIENTS)))


def trim_alpha_rad(a: Aero, mach):
    """The trim α (rad) of the table at Mach ``mach`` and β = 0 (docs/model.md §4a): the root of
    the interpolated m_z(M, α, 0) = k_mz c_mz + δ_mz nearest α = 0, exact for the interpolant
    (linear in α within a cell); NaN where m_z has no root on the α axis."""
    t = a.table
    k, off = a.table_factors.mz, a.table_offsets.mz
    # m_z at every α node, interpolated in (M, β): shape (n_α,)
    nodes = interpolate((t.mach, t.beta_rad), jnp.moveaxis(t.values[INDEX["mz"]], 1, 0),
                        (mach, jnp.zeros_like(mach)))
    m = k * nodes + off
    m0, m1 = m[:-1], m[1:]
    a0, a1 = t.alpha_rad[:-1], t.alpha_rad[1:]
    crosses = (m0 * m1 <= 0.0) & (m0 != m1)
    safe = jnp.where(crosses, m0 - m1, 1.0)
    roots = a0 + (a1 - a0) * m0 / safe
    distance = jnp.where(crosses, jnp.abs(roots), jnp.inf)
    best = jnp.argmin(distance)
    return jnp.where(jnp.any(crosses), roots[best], jnp.nan)


def sample_analytic(a: Aero, mach, alpha_rad, beta_rad) -> dict[str, np.ndarray]:
    """The analytic model's coefficients (paper eqs. 11, 14) on the grid (mach × alpha_rad ×
    beta_rad, each (n_k,)): each name of ``TABLE_COEFFICIENTS`` → (n_M, n_α, n_β), numpy.
    c_x is the drag c_x0 + c_x^α α² + c_x^β² β² (eq. 11's −x_v component, negated)."""
    from marv_jax.model import aero

    a = dataclasses.replace(a, model=AeroModel.ANALYTIC)
    M, al, be = np.meshgrid(np.asarray(mach, float), np.asarray(alpha_rad, float),
                            np.asarray(beta_rad, float), indexing="ij")
    al_j, be_j = jnp.asarray(al), jnp.asarray(be)
    force = aero.force_coefficients_velocity(a, al_j, be_j)
    ones = np.ones_like(M)
    out = {
        "cx": -force[0], "cy": force[1], "cz": force[2],
        "mx": a.mx0 + a.mx_beta * be_j, "my": a.my_beta * be_j, "mz": a.mz0 + a.mz_alpha * al_j,
        "mx_wx": a.mx_wx * ones, "mx_wy": a.mx_wy * ones, "my_wy": a.my_wy * ones,
        "mz_wz": a.mz_wz * ones, "my_betadot": a.my_betadot * ones,
        "mz_alphadot": a.mz_alphadot * ones,
    }
    return {name: np.asarray(out[name], float) for name in TABLE_COEFFICIENTS}
