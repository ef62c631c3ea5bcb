"""A campaign's dispersion entries: which parameters a draw sets and from what distribution, and
the range of values each can produce.

A dispersion names a parameter by its YAML path (``aero.cy_alpha``) and a distribution; values
are in YAML units (degrees). ``paths`` with an optional ``group`` name makes several parameters
share ONE draw (``relative`` then scales every one by the same factor 1 + s·pct/100)::

    dispersions:
      - {path: aero.cy_alpha, dist: relative, pct: 30}             # uniform ±30 % of nominal
      - {path: wind.azimuth_deg, dist: uniform, low: 0, high: 360}
      - {path: vehicle.mass_kg, dist: normal, mean: 900, std: 10, truncate: 3}
      - {path: vehicle.inertia_x_kgm2, dist: choice, values: [140, 150, 160]}
      - {path: wind.scale, dist: fixed, value: 1.0}
      - {group: aero_all, paths: [aero.cx0, aero.cy_alpha], dist: relative, pct: 30}

``dist: grid`` entries (``values: [v1, v2, ...]``, distinct) are the axes of a ``sampler: grid``
campaign (``campaign``). ``relative`` with ``shape: normal`` has 1σ = pct/3 and is truncated at
±3σ, so its range is exactly ±pct, like the uniform shape. Checks that need the scenario (nominal
values, positivity) are ``campaign_checks``'.

Each distribution owns its maps (the one place the distribution is switched on): ``inverse_cdf(u,
nominal)`` (uniforms in [0, 1) → values in YAML units), its analytic slope ``inverse_cdf_slope``
(dx/du, for the gradient studies' chain rule), ``value_range(nominal)`` (the smallest and largest
value it can give) and ``group_factor(u)`` (what a group's column holds). numpy and scipy only:
the schema stays JAX-free.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
import pydantic
from pydantic import BaseModel, ConfigDict, Field

from marv_jax.scenario.config.errors import did_you_mean
from marv_jax.scenario.config.units import is_gain_path, scalar_paths

DISTRIBUTIONS = ("uniform", "normal", "relative", "choice", "fixed", "grid")
_FINITE = {"allow_inf_nan": False}
U_EPS = 2.0**-53  # the uniforms are clipped to [U_EPS, 1 − U_EPS] before a normal's Φ⁻¹


def _normal(u, lo_z=-np.inf, hi_z=np.inf):
    """Φ⁻¹ of the uniforms ``u``, truncated to [lo_z, hi_z] (standard units)."""
    from scipy import special

    u = np.clip(u, U_EPS, 1.0 - U_EPS)
    if np.isinf(lo_z) and np.isinf(hi_z):
        return special.ndtri(u)
    pa, pb = special.ndtr(lo_z), special.ndtr(hi_z)
    return np.clip(special.ndtri(pa + u * (pb - pa)), lo_z, hi_z)


def _normal_slope(u, lo_z=-np.inf, hi_z=np.inf):
    """dz/du of :func:`_normal` (the map inside its clip of u): 1/φ(z), times Φ(b) − Φ(a) when
    truncated to [a, b]."""
    from scipy import special

    u = np.clip(u, U_EPS, 1.0 - U_EPS)
    if np.isinf(lo_z) and np.isinf(hi_z):
        z, mass = special.ndtri(u), 1.0
    else:
        pa, pb = special.ndtr(lo_z), special.ndtr(hi_z)
        z, mass = np.clip(special.ndtri(pa + u * (pb - pa)), lo_z, hi_z), pb - pa
    return mass * math.sqrt(2.0 * math.pi) * np.exp(0.5 * z * z)


def _unknown_path(path: str) -> str:
    return (f"unknown parameter path '{path}' (a YAML path such as 'aero.cy_alpha'; every one "
            "is listed by config.scalar_paths())" + did_you_mean(path, scalar_paths()))


class _DispersionBase(BaseModel):
    model_config = ConfigDict(extra="forbid")
    path: str | None = Field(None, description="YAML path of one parameter (aero.cy_alpha)")
    paths: list[str] | None = Field(None, min_length=1,
                                    description="several parameters sharing one draw")
    group: str | None = Field(None, pattern=r"^[A-Za-z0-9_]+$",
                              description="name of a group of paths (a column group.<name>)")

    @pydantic.field_validator("path")
    @classmethod
    def _known_path(cls, v):
        if v is not None and v not in scalar_paths() and not is_gain_path(v):
            raise ValueError(_unknown_path(v))
        return v

    @pydantic.field_validator("paths")
    @classmethod
    def _known_paths(cls, v):
        if v is None:
            return v
        known = scalar_paths()
        for p in v:
            if p not in known and not is_gain_path(p):
                raise ValueError(_unknown_path(p))
        if len(set(v)) != len(v):
            raise ValueError("a path appears twice in the group")
        return v

    @pydantic.model_validator(mode="after")
    def _one_target(self):
        if (self.path is None) == (self.paths is None):
            raise ValueError("give exactly one of 'path' (one parameter) or 'paths' (a group)")
        if self.group is not None and self.paths is None:
            raise ValueError("'group' names a list of 'paths'")
        return self

    @property
    def targets(self) -> list[str]:
        return [self.path] if self.path is not None else list(self.paths or [])

    def inverse_cdf(self, u, nominal: float) -> np.ndarray:
        """Values (YAML units) of the uniforms ``u`` (n,) in [0, 1); ``nominal``: the
        parameter's base value (used by ``relative``)."""
        raise NotImplementedError

    def inverse_cdf_slope(self, u, nominal: float) -> np.ndarray:
        """d/du of :meth:`inverse_cdf` (YAML units per unit u), analytic, at the same ``u``; 0
        for the discrete distributions (steps, no slope)."""
        return np.zeros_like(np.asarray(u, dtype=np.float64))

    def value_range(self, nominal: float) -> tuple[float, float]:
        """Smallest and largest value the dispersion can produce (YAML units)."""
        raise NotImplementedError

    def group_factor(self, u) -> np.ndarray:
        """The value a group's column holds: the shared value (a relative group: its factor)."""
        return self.inverse_cdf(u, 0.0)


class UniformDispersion(_DispersionBase):
    """Uniform on [low, high) (YAML units)."""

    dist: Literal["uniform"]
    low: float = Field(..., **_FINITE)
    high: float = Field(..., **_FINITE)

    @pydantic.field_validator("high")
    @classmethod
    def _ordered(cls, v, info):
        low = info.data.get("low")
        if low is not None and low > v:
            raise ValueError(f"low ({low:g}) > high ({v:g})")
        return v

    def inverse_cdf(self, u, nominal: float) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        return self.low + u * (self.high - self.low)

    def inverse_cdf_slope(self, u, nominal: float) -> np.ndarray:
        return np.full_like(np.asarray(u, dtype=np.float64), self.high - self.low)

    def value_range(self, nominal: float) -> tuple[float, float]:
        return self.low, self.high


class NormalDispersion(_DispersionBase):
    """Normal N(mean, std²); ``truncate``: k (±k σ) or [low, high] (YAML units)."""

    dist: Literal["normal"]
    mean: float = Field(..., **_FINITE)
    std: float = Field(..., ge=0.0, **_FINITE)
    truncate: float | tuple[float, float] | None = None

    @pydantic.field_validator("truncate")
    @classmethod
    def _truncation(cls, v):
        if v is None:
            return v
        if isinstance(v, tuple):
            if not all(math.isfinite(x) for x in v) or v[0] >= v[1]:
                raise ValueError(f"truncate [low, high] needs finite low < high, got {list(v)}")
        elif not (math.isfinite(v) and v > 0):
            raise ValueError(f"truncate k (in σ) must be > 0, got {v:g}")
        return v

    def z_bounds(self) -> tuple[float, float]:
        """The truncation in standard units: (−∞, ∞) untruncated, ±k for ``truncate: k``,
        ((lo − mean)/std, (hi − mean)/std) for ``truncate: [lo, hi]``."""
        if self.truncate is None:
            return -np.inf, np.inf
        if isinstance(self.truncate, tuple):
            lo, hi = self.truncate
            return (lo - self.mean) / self.std, (hi - self.mean) / self.std
        return -self.truncate, self.truncate

    def inverse_cdf(self, u, nominal: float) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        if self.std == 0.0:
            return np.full_like(u, self.mean)
        value = self.mean + self.std * _normal(u, *self.z_bounds())
        if isinstance(self.truncate, tuple):
            value = np.clip(value, *self.truncate)
        return value

    def inverse_cdf_slope(self, u, nominal: float) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        if self.std == 0.0:
            return np.zeros_like(u)
        return self.std * _normal_slope(u, *self.z_bounds())

    def value_range(self, nominal: float) -> tuple[float, float]:
        if self.std == 0:
            return self.mean, self.mean
        if self.truncate is None:
            return -math.inf, math.inf
        if isinstance(self.truncate, tuple):
            return self.truncate
        return self.mean - self.truncate * self.std, self.mean + self.truncate * self.std


class RelativeDispersion(_DispersionBase):
    """nominal · (1 + s · pct/100), s uniform on [−1, 1) or normal (σ = 1/3) truncated to ±1."""

    dist: Literal["relative"]
    pct: float = Field(..., ge=0.0, **_FINITE)
    shape: Literal["uniform", "normal"] = "uniform"
    allow_sign_change: bool = Field(False, description="pct ≥ 100 reverses the parameter's sign "
                                    "in some draws: refused unless this says it is meant")

    def inverse_cdf(self, u, nominal: float) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        s = 2.0 * u - 1.0 if self.shape == "uniform" else _normal(u, -3.0, 3.0) / 3.0
        return nominal * (1.0 + s * (self.pct / 100.0))

    def inverse_cdf_slope(self, u, nominal: float) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        ds = (np.full_like(u, 2.0) if self.shape == "uniform"
              else _normal_slope(u, -3.0, 3.0) / 3.0)
        return nominal * (self.pct / 100.0) * ds

    def value_range(self, nominal: float) -> tuple[float, float]:
        a, b = nominal * (1 - self.pct / 100), nominal * (1 + self.pct / 100)
        return min(a, b), max(a, b)

    def group_factor(self, u) -> np.ndarray:
        return self.inverse_cdf(u, 1.0)  # the shared factor 1 + s·pct/100


class ChoiceDispersion(_DispersionBase):
    """One of ``values``, equally likely."""

    dist: Literal["choice"]
    values: list[float] = Field(..., min_length=1)

    @pydantic.field_validator("values")
    @classmethod
    def _finite(cls, v):
        if not all(math.isfinite(x) for x in v):
            raise ValueError("values must be finite numbers")
        return v

    def inverse_cdf(self, u, nominal: float) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        values = np.asarray(self.values, dtype=np.float64)
        idx = np.minimum((u * len(values)).astype(np.int64), len(values) - 1)
        return values[idx]

    def value_range(self, nominal: float) -> tuple[float, float]:
        return min(self.values), max(self.values)


class GridDispersion(ChoiceDispersion):
    """An axis of a ``grid`` campaign: every one of ``values`` (finite, distinct), in every cell
    of the full factorial of the axes (``sampler: grid`` only)."""

    dist: Literal["grid"]  # type: ignore[assignment]

    @pydantic.field_validator("values")
    @classmethod
    def _distinct(cls, v):
        if len(set(v)) != len(v):
            raise ValueError(f"the values of a grid axis must be distinct, got {list(v)}")
        return v


class FixedDispersion(_DispersionBase):
    """Always ``value`` (a column in the output, e.g. to pin a parameter in a sweep)."""

    dist: Literal["fixed"]
    value: float = Field(..., **_FINITE)

    def inverse_cdf(self, u, nominal: float) -> np.ndarray:
        return np.full_like(np.asarray(u, dtype=np.float64), self.value)

    def value_range(self, nominal: float) -> tuple[float, float]:
        return self.value, self.value


Dispersion = Annotated[
    UniformDispersion | NormalDispersion | RelativeDispersion | ChoiceDispersion
    | GridDispersion | FixedDispersion, Field(discriminator="dist")]


def clean_loc(loc: tuple) -> tuple:
    """Drop the discriminator tags pydantic inserts after a dispersion's index."""
    out: list = []
    for i, part in enumerate(loc):
        if (part in DISTRIBUTIONS and i >= 2 and out[:1] == ["dispersions"]
                and isinstance(loc[i - 1], int)):
            continue
        out.append(part)
    return tuple(out)
