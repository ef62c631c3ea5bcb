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
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import pydantic
from pydantic import BaseModel, ConfigDict, Field

from marv_jax.scenario.config.errors import did_you_mean
from marv_jax.scenario.config.units import scalar_paths

DISTRIBUTIONS = ("uniform", "normal", "relative", "choice", "fixed", "grid")
_FINITE = {"allow_inf_nan": False}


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
        if v is not None and v not in scalar_paths():
            raise ValueError(_unknown_path(v))
        return v

    @pydantic.field_validator("paths")
    @classmethod
    def _known_paths(cls, v):
        if v is None:
            return v
        known = scalar_paths()
        for p in v:
            if p not in known:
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


class RelativeDispersion(_DispersionBase):
    """nominal · (1 + s · pct/100), s uniform on [−1, 1) or normal (σ = 1/3) truncated to ±1."""

    dist: Literal["relative"]
    pct: float = Field(..., ge=0.0, **_FINITE)
    shape: Literal["uniform", "normal"] = "uniform"
    allow_sign_change: bool = Field(False, description="pct ≥ 100 reverses the parameter's sign "
                                    "in some draws: refused unless this says it is meant")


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


Dispersion = Annotated[
    UniformDispersion | NormalDispersion | RelativeDispersion | ChoiceDispersion
    | GridDispersion | FixedDispersion, Field(discriminator="dist")]


def dispersion_range(d, nominal: float) -> tuple[float, float]:
    """Smallest and largest value a dispersion can produce (YAML units)."""
    if d.dist == "uniform":
        return d.low, d.high
    if d.dist == "normal":
        if d.std == 0:
            return d.mean, d.mean
        if d.truncate is None:
            return -math.inf, math.inf
        if isinstance(d.truncate, tuple):
            return d.truncate
        return d.mean - d.truncate * d.std, d.mean + d.truncate * d.std
    if d.dist == "relative":
        a, b = nominal * (1 - d.pct / 100), nominal * (1 + d.pct / 100)
        return min(a, b), max(a, b)
    if d.dist in ("choice", "grid"):
        return min(d.values), max(d.values)
    return d.value, d.value


def clean_loc(loc: tuple) -> tuple:
    """Drop the discriminator tags pydantic inserts after a dispersion's index."""
    out: list = []
    for i, part in enumerate(loc):
        if (part in DISTRIBUTIONS and i >= 2 and out[:1] == ["dispersions"]
                and isinstance(loc[i - 1], int)):
            continue
        out.append(part)
    return tuple(out)
