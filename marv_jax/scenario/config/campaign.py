"""The campaign's schema: a scenario with a seed, a sample count, a sampler, its dispersions, the
histories to re-run, the chunk size and the precision.

``sampler: grid`` (a full factorial with Monte-Carlo repeats): the ``dist: grid`` entries
(``values: [v1, v2, ...]``, distinct) are the axes of the grid; every other entry is drawn as the
``mc`` sampler draws it, so each cell carries repeats of the other dispersions. ``samples`` is a
whole multiple of the number of cells (sampling.py tells which sample goes to which cell);
``dist: grid`` needs ``sampler: grid`` and ``sampler: grid`` needs an axis::

    sampler: grid
    samples: 36                                                    # 9 cells × 4 repeats
    dispersions:
      - {path: controller.omega_n, dist: grid, values: [30, 50, 80]}
      - {path: actuator.rate_max_mps, dist: grid, values: [1.0, 2.0, 4.0]}
      - {path: aero.cy_alpha, dist: relative, pct: 30}             # drawn per sample (mc)
"""

from __future__ import annotations

import enum
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, create_model

from marv_jax.model import columns as _metrics
from marv_jax.scenario.config.dispersions import Dispersion
from marv_jax.scenario.config.schema import Scenario


class SamplerKind(enum.StrEnum):
    """How a campaign's samples are drawn (docs/yaml.md ``sampler``): ``mc`` (sample i from the
    key fold_in(seed, i): grows in place), ``lhs`` and ``sobol`` (designs over all samples),
    ``grid`` (a full factorial of the ``grid`` dispersions, the others as ``mc``)."""

    MC = "mc"
    LHS = "lhs"
    SOBOL = "sobol"
    GRID = "grid"


class Precision(enum.StrEnum):
    """The kernel's floating-point type (``float64`` the default, ``float32`` compared to it)."""

    FLOAT64 = "float64"
    FLOAT32 = "float32"


SAMPLERS = tuple(s.value for s in SamplerKind)
PRECISIONS = tuple(s.value for s in Precision)


class HistoriesConfig(BaseModel):
    """Full histories re-run after the sweep: the first ``first`` samples and the ``worst``
    samples by ``metric`` (a metric column, or the name of one of the campaign's
    ``requirements``: largest first, smallest first for a ``min`` requirement; a NaN metric,
    i.e. a failed run, ranks worst)."""

    model_config = ConfigDict(extra="forbid")
    first: int = Field(4, ge=0)
    worst: int = Field(4, ge=0)
    metric: str = Field("overshoot_pct", description="a metric column ("
                        + ", ".join(_metrics.METRIC_COLUMNS) + ") or a requirement's name")
    save_every: int = Field(10, ge=1)


class OutputsConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    histories: HistoriesConfig = Field(default_factory=HistoriesConfig)


Campaign = create_model(
    "Campaign", __base__=Scenario,
    air_normals=(None, Field(None, description="not in a campaign: each sample draws its own")),
    noise_seeds=(None, Field(None, description="not in a campaign: each sample draws its own")),
    noise_block_starts_s=(None, Field(None, description="not in a campaign")),
    name=(str, Field(..., pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$",
                     description="campaign name; the default output is results/<name>/")),
    seed=(int, Field(..., ge=0, lt=2**63)),
    samples=(int, Field(..., gt=0, lt=2**32)),
    sampler=(SamplerKind, SamplerKind.MC),
    dispersions=(list[Dispersion], Field(..., min_length=1)),
    outputs=(OutputsConfig, Field(default_factory=OutputsConfig)),
    chunk_size=(int, Field(1024, gt=0, description="samples per part file (and per kernel call)")),
    precision=(Precision, Precision.FLOAT64),
    bounds=(list[dict[str, Any]] | None,
            Field(None, description="requirements for `marv check` (opaque here)")),
)


def grid_cells(c) -> tuple[int, ...]:
    """The shape of a campaign's grid: the number of values of each ``dist: grid`` entry, in
    list order (empty for a campaign without grid axes)."""
    return tuple(len(d.values) for d in c.dispersions if d.dist == "grid")
