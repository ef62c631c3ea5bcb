"""A scenario's ``requirements:``: user metrics, each a reduction of a named signal over a
window, computed in the scan and written to the rows as a column of its own (docs/model.md
§10b)::

    requirements:
      - name: max_beta_after_cmd_deg     # the row column (its unit ends the name)
        signal: beta                     # types.RequirementSignal
        reduce: max_abs                  # max_abs | max | min | mean | integral | time_above
        window: after_command            # whole | before_command | after_command
                                         # | {from_s: .., to_s: ..}
      - {name: beta_above_2deg_s, signal: beta, reduce: time_above, threshold: 2.0}

One entry's checks are its model's (an unknown signal, reduce or window with a did-you-mean
hint, a ``time_above`` without ``threshold`` or a threshold on another reduction, a span with
``from_s`` ≥ ``to_s``, a name that does not end with its unit); the list's
(:func:`requirement_problems`: a duplicate name, one that clashes with a row column, a span
the flight never reaches) are located at the entry's key.
"""

from __future__ import annotations

import math
import typing
from typing import Any

import pydantic
from pydantic import BaseModel, ConfigDict, Field

from marv_jax.model.columns import AIR_COLUMNS, LABEL_COLUMNS, METRIC_COLUMNS
from marv_jax.model.types import (
    RequirementReduce,
    RequirementSignal,
    RequirementWindow,
    requirement_unit,
)
from marv_jax.scenario.config.errors import did_you_mean

# Row columns a requirement may not be named after (the id, the status, the metrics, the air
# summaries, the onset labels, the scan's internal onset code and the noise seed of a ``marv
# rare`` row; an input column is a dotted YAML path, which no name matches).
RESERVED_COLUMNS = ("sample_id", "status", *METRIC_COLUMNS, *AIR_COLUMNS, *LABEL_COLUMNS,
                    "onset_cause_code", "noise_seed")
NAMED_WINDOWS = tuple(w.value for w in RequirementWindow if w != RequirementWindow.SPAN)


def _enum_value(enum_cls: type, value: Any, what: str, known: typing.Sequence[str]):
    """``value`` as a member of ``enum_cls`` (a member passes), else ValueError with the known
    values and a did-you-mean hint."""
    if isinstance(value, enum_cls):
        return value
    if isinstance(value, str) and value in known:
        return enum_cls(value)
    hint = did_you_mean(value, known) if isinstance(value, str) else ""
    raise ValueError(f"unknown {what} {value!r} (one of {', '.join(known)}){hint}")


class SpanWindow(BaseModel):
    """A time span of the flight: the samples with from_s ≤ t < to_s."""

    model_config = ConfigDict(extra="forbid")
    from_s: float = Field(ge=0.0, allow_inf_nan=False, description="start of the span (in it)")
    to_s: float = Field(allow_inf_nan=False, description="end of the span (not in it)")

    @pydantic.model_validator(mode="after")
    def _ordered(self):
        if self.from_s >= self.to_s:
            raise ValueError(f"from_s = {self.from_s:g} s must be before to_s = {self.to_s:g} s")
        return self


class RequirementConfig(BaseModel):
    """One requirement: ``reduce`` of ``signal`` over ``window`` (docs/model.md §10b)."""

    model_config = ConfigDict(extra="forbid")
    name: str = Field(pattern=r"^[a-z][a-z0-9_]*$", description=(
        "the row column it becomes (lower case, digits, '_'), ending with its unit: the "
        "signal's (`_deg` for an angle, `_dps`, `_m`, `_mps`, `_n`, `_w`, `_pa`; none for "
        "mach), `<unit>_s` for an integral, `_s` for time_above"))
    signal: RequirementSignal = Field(description="the signal reduced")
    reduce: RequirementReduce = Field(description="how the window's samples are reduced")
    window: RequirementWindow | SpanWindow = Field(
        RequirementWindow.WHOLE,
        description="whole, before_command (t < t_c), after_command (t ≥ t_c) or "
                    "{from_s, to_s} (from_s ≤ t < to_s)")
    threshold: float | None = Field(None, allow_inf_nan=False, description=(
        "time_above only: the level the signal is above, in its unit (degrees for an angle)"))

    @pydantic.field_validator("signal", mode="before")
    @classmethod
    def _signal(cls, v):
        return _enum_value(RequirementSignal, v, "signal",
                           [s.value for s in RequirementSignal])

    @pydantic.field_validator("reduce", mode="before")
    @classmethod
    def _reduce(cls, v):
        return _enum_value(RequirementReduce, v, "reduce",
                           [r.value for r in RequirementReduce])

    @pydantic.field_validator("window", mode="before")
    @classmethod
    def _window(cls, v):
        if isinstance(v, SpanWindow):
            return v
        if isinstance(v, dict):  # one message at ``window``, not one per member of the union
            try:
                return SpanWindow.model_validate(v)
            except pydantic.ValidationError as err:
                raise ValueError("; ".join(
                    f"{'.'.join(str(x) for x in e['loc']) or 'window'}: {e['msg']}"
                    for e in err.errors())) from None
        return _enum_value(RequirementWindow, v, "window", NAMED_WINDOWS)

    @pydantic.model_validator(mode="after")
    def _consistent(self):
        above = self.reduce == RequirementReduce.TIME_ABOVE
        if above and self.threshold is None:
            raise ValueError("reduce: time_above needs a 'threshold' (in the signal's unit)")
        if not above and self.threshold is not None:
            raise ValueError(f"'threshold' is for reduce: time_above only, not {self.reduce}")
        unit = requirement_unit(self.signal, self.reduce)
        if unit and not self.name.endswith("_" + unit):
            raise ValueError(f"name {self.name!r}: a {self.reduce} of {self.signal} is in "
                             f"{unit}; end the name with '_{unit}' (units in the column "
                             "names)")
        return self

    @property
    def window_kind(self) -> RequirementWindow:
        return RequirementWindow.SPAN if isinstance(self.window, SpanWindow) else self.window

    @property
    def span_s(self) -> tuple[float, float]:
        """(from_s, to_s) of a span window; (0, +∞) for the others (unused by them)."""
        if isinstance(self.window, SpanWindow):
            return self.window.from_s, self.window.to_s
        return 0.0, math.inf


def requirement_columns(sc) -> list[str]:
    """The row columns of a scenario's or campaign's requirements, in their order."""
    return [r.name for r in getattr(sc, "requirements", None) or ()]


def requirement_problems(sc) -> list[tuple[tuple, str]]:
    """The requirements' checks of several keys, each at its entry's key: a name used twice or
    one of a row column (``RESERVED_COLUMNS``, with a hint when close to one), a span that
    starts at or after the end of the flight (``sim.duration_s``)."""
    problems: list[tuple[tuple, str]] = []
    seen: dict[str, int] = {}
    for i, r in enumerate(getattr(sc, "requirements", None) or ()):
        if r.name in seen:
            problems.append((("requirements", i, "name"),
                             f"'{r.name}' is also the name of requirements[{seen[r.name]}] "
                             "(each is a row column of its own)"))
        seen.setdefault(r.name, i)
        if r.name in RESERVED_COLUMNS:
            problems.append((("requirements", i, "name"),
                             f"'{r.name}' is a row column already (a built-in metric): "
                             "choose another name"))
        if r.window_kind == RequirementWindow.SPAN and r.span_s[0] >= sc.sim.duration_s:
            problems.append((("requirements", i, "window", "from_s"),
                             f"the span starts at {r.span_s[0]:g} s, not before the flight ends "
                             f"(sim.duration_s = {sc.sim.duration_s:g} s): it holds no sample"))
    return problems
