"""A campaign's checks against its scenario: the dispersions inside each parameter's domain,
unique paths and groups, the grid's axes and sample count, the flight computer's dispersed
timing, every end of every range valid as a fixed value (refused: problems); and what it
probably did not mean (a range written in another unit, a base value the dispersion replaces:
warned)."""

from __future__ import annotations

import math
import typing

import pydantic

from marv_jax.model.columns import METRIC_COLUMNS
from marv_jax.model.types import RequirementReduce
from marv_jax.scenario.config.campaign import Campaign, SamplerKind, grid_cells
from marv_jax.scenario.config.checks import (
    GRID_TIMED,
    handover_problems,
    scenario_problems,
    timing_problem,
)
from marv_jax.scenario.config.dispersions import clean_loc
from marv_jax.scenario.config.errors import ConfigError, config_error, did_you_mean
from marv_jax.scenario.config.requirements import requirement_columns
from marv_jax.scenario.config.schema import NON_NEGATIVE, POSITIVE
from marv_jax.scenario.config.units import nominal_value, unit_slip
from marv_jax.scenario.config.yamlio import read_yaml


def _sign_flip_fraction(d) -> float:
    """P(1 + s·pct/100 < 0) for a relative dispersion: s uniform on [−1, 1), or z/3 with z a
    standard normal truncated to ±3."""
    s0 = -100.0 / d.pct
    if d.shape == "uniform":
        return max(0.0, (s0 + 1.0) / 2.0)
    from scipy.stats import truncnorm

    return float(truncnorm.cdf(3.0 * s0, -3.0, 3.0))


def check_campaign(c) -> list[tuple[tuple, str]]:
    """Checks that need the scenario: unique paths and groups, relative dispersions of a nonzero
    nominal, every attainable value inside the parameter's domain (positive, non-negative)."""
    problems: list[tuple[tuple, str]] = []
    seen: dict[str, int] = {}
    groups: set[str] = set()
    for i, d in enumerate(c.dispersions):
        key = "path" if d.path is not None else "paths"
        if d.group is not None:
            if d.group in groups:
                problems.append((("dispersions", i, "group"), f"group '{d.group}' is used twice"))
            groups.add(d.group)
        for path in d.targets:
            if path in seen:
                problems.append(((("dispersions", i, key)),
                                 f"'{path}' is already dispersed by dispersions.{seen[path]}"))
                continue
            seen[path] = i
            nominal = nominal_value(c, path)
            if d.dist == "relative" and nominal == 0.0:
                problems.append((("dispersions", i, key),
                                 f"'{path}' has nominal value 0: a relative dispersion of it "
                                 "does nothing (use uniform or normal)"))
                continue
            lo, hi = d.value_range(nominal)
            if (d.dist == "relative" and d.pct >= 100.0 and not d.allow_sign_change
                    and path not in POSITIVE and path not in NON_NEGATIVE):
                problems.append((("dispersions", i, "pct"),
                                 f"relative ±{d.pct:g} % reverses the sign of '{path}' (nominal "
                                 f"{nominal:g}) in {100 * _sign_flip_fraction(d):.3g} % of the "
                                 "draws; write allow_sign_change: true if that is meant"))
                continue
            if d.dist == "normal":
                field = "truncate" if d.std > 0 else "mean"
            else:
                field = {"relative": "pct", "uniform": "low", "choice": "values",
                         "grid": "values", "fixed": "value"}[d.dist]
            what = (f"relative ±{d.pct:g} % of {nominal:g}" if d.dist == "relative"
                    else f"range [{lo:g}, {hi:g}]")
            if path in POSITIVE and not lo > 0:
                hint = (" (it needs a truncation: truncate: k or [low, high] with low > 0)"
                        if d.dist == "normal" and d.truncate is None else "")
                problems.append((("dispersions", i, field),
                                 f"{what} crosses zero for '{path}', which must stay > 0{hint}"))
            elif path in NON_NEGATIVE and not lo >= 0:
                problems.append((("dispersions", i, field),
                                 f"{what} goes below zero for '{path}', which must stay ≥ 0"))
            if path in GRID_TIMED:
                problems += _timed_dispersion_problems(c, d, i, path, field)
    scenario_keys = {loc for loc, _ in handover_problems(c)}
    problems += [p for p in handover_problems(c, seen) if p[0] not in scenario_keys]
    return problems


def histories_metric_problems(c) -> list[tuple[tuple, str]]:
    """``outputs.histories.metric``: a metric column or the name of one of the campaign's
    requirements (did-you-mean among both)."""
    metric = c.outputs.histories.metric
    known = [*METRIC_COLUMNS, *requirement_columns(c)]
    if metric in known:
        return []
    return [(("outputs", "histories", "metric"),
             f"'{metric}' is neither a metric column nor a requirement's name"
             + did_you_mean(metric, known))]


def histories_lower_is_worse(c) -> bool:
    """Whether the histories' worst samples are the smallest ``metric``: a ``min`` requirement
    (its natural bound is from below)."""
    metric = c.outputs.histories.metric
    return any(r.name == metric and r.reduce == RequirementReduce.MIN
               for r in getattr(c, "requirements", None) or ())


def _nearest_multiples(samples: int, n_cells: int) -> list[int]:
    below = (samples // n_cells) * n_cells
    return [m for m in (below, below + n_cells) if 0 < m < 2**32]


def grid_problems(c) -> list[tuple[tuple, str]]:
    """The sampler and the ``dist: grid`` entries agree: grid axes only with ``sampler: grid``,
    which needs at least one, and ``samples`` a whole multiple of the number of cells."""
    axes = [i for i, d in enumerate(c.dispersions) if d.dist == "grid"]
    if c.sampler != SamplerKind.GRID:
        return [(("dispersions", i, "dist"),
                 f"dist: grid is an axis of a grid campaign: it needs sampler: grid (this "
                 f"campaign's sampler is {c.sampler}; for a random pick of values use dist: "
                 "choice)") for i in axes]
    if not axes:
        return [(("sampler",), "sampler: grid needs at least one grid axis: a dispersion with "
                 "dist: grid and values: [v1, v2, ...]")]
    shape = grid_cells(c)
    n_cells = math.prod(shape)
    if c.samples % n_cells:
        valid = _nearest_multiples(c.samples, n_cells)
        nearest = (f"the nearest valid counts are {valid[0]} and {valid[1]}" if len(valid) == 2
                   else f"the nearest valid count is {valid[0]}")
        return [(("samples",), f"{c.samples} is not a whole multiple of the grid's {n_cells} "
                 f"cells ({' × '.join(map(str, shape))}): {nearest}")]
    return []


def _timed_dispersion_problems(c, d, i: int, path: str, field: str) -> list:
    """A dispersed flight-computer rate or delay takes values from a list, each fitting the
    step grid; rate 0 (the continuous law) is not mixed with sampled rates."""
    values = getattr(d, "values", None)
    if values is None and d.dist == "fixed":
        values = [d.value]
    if values is None:
        return [(("dispersions", i, "dist"),
                 f"'{path}' must fit the step grid: give its values as a list (dist: choice or "
                 f"grid), not a {d.dist} distribution")]
    out = []
    for v in values:
        msg = timing_problem(path, v, c.sim.dt_s)
        if msg:
            out.append((("dispersions", i, field), f"'{path}': {msg}"))
    if path == "controller.rate_hz" and 0 in values:
        out.append((("dispersions", i, field),
                    "rate 0 (the continuous law) cannot share a campaign with sampled rates: "
                    "run it as its own campaign"))
    return out


def _range_field(d, pick: int = 0) -> str:
    """The key of a dispersion entry that sets its smallest (``pick`` 0) or largest (1) value,
    where an error about that value points."""
    if d.dist == "normal":
        return "truncate" if d.std > 0 and d.truncate is not None else "mean"
    return {"relative": "pct", "uniform": ("low", "high")[pick], "choice": "values",
            "grid": "values", "fixed": "value"}[d.dist]


def _set_path(data: dict, path: str, value: float) -> None:
    node = data
    for key in path.split(".")[:-1]:
        child = node.get(key)
        node[key] = child = dict(child) if isinstance(child, dict) else {}
        node = child
    node[path.split(".")[-1]] = value


def support_problems(data: dict, c) -> list[tuple[tuple, str]]:
    """A dispersion's values are validated as a fixed value is (docs/yaml.md): the campaign
    with an entry's smallest values, then its largest (``value_range``; a group's paths
    together, as they are drawn), written as the base values of its paths — and the entry
    a ``fixed`` one at them — must pass every check of the scenario and the campaign (the
    other entries as they are). Each problem is located at the entry's range key."""
    problems: list[tuple[tuple, str]] = []
    for i, d in enumerate(c.dispersions):
        for end, pick in (("smallest", 0), ("largest", 1)):
            values = {p: d.value_range(nominal_value(c, p))[pick] for p in d.targets}
            if not all(math.isfinite(v) for v in values.values()):
                continue  # an untruncated normal: no end to check
            sub = {k: v for k, v in data.items()}
            for path, value in values.items():
                _set_path(sub, path, value)
            entries = list(sub["dispersions"])
            entries[i:i + 1] = [{"path": p, "dist": "fixed", "value": v} for p, v in
                                values.items()]
            sub["dispersions"] = entries
            try:
                c_end = Campaign.model_validate(sub)
            except pydantic.ValidationError as err:
                found = [(clean_loc(tuple(e["loc"])), e["msg"]) for e in err.errors()]
            else:
                found = scenario_problems(c_end) + check_campaign(c_end)
            at = ", ".join(f"{p} = {v:g}" for p, v in values.items())
            for loc, msg in found:
                where = ".".join(str(x) for x in loc)
                problem = (("dispersions", i, _range_field(d, pick)),
                           f"its {end} value ({at}) is refused as a fixed value: key "
                           f"'{where}': {msg}")
                if problem not in problems:
                    problems.append(problem)
    return problems


# the paths the controller's nominal model takes from the base (to_params' NominalModel)
_NOMINAL_MODEL = ("vehicle.", "aero.", "atmosphere.density_factor")


def campaign_warnings(c) -> list[tuple[tuple, str]]:
    """What a campaign probably did not mean (warned, not refused; located like a problem): a
    dispersion's range implausible for its unit (``unit_slip``), and a base value written in
    the file outside the range of the dispersion that replaces it in every run (``relative``
    scales the base value instead)."""
    out: list[tuple[tuple, str]] = []
    for i, d in enumerate(c.dispersions):
        for path in d.targets:
            nominal = nominal_value(c, path)
            lo, hi = d.value_range(nominal)
            if d.dist != "relative" and (slip := unit_slip(path, lo, hi, nominal)):
                out.append((("dispersions", i, _range_field(d, slip[0])), f"'{path}': {slip[1]}"))
            section = c
            for part in path.split(".")[:-1]:
                section = getattr(section, part)
            name = path.split(".")[-1]  # a plug-in's gains are a mapping (docs/autopilot.md)
            written = name in (section if isinstance(section, dict)
                               else section.model_fields_set if section is not None else ())
            if d.dist != "relative" and written and not lo <= nominal <= hi:
                keeps = ("; the controller's nominal model keeps it"
                         if path.startswith(_NOMINAL_MODEL) else "")
                out.append((tuple(path.split(".")),
                            f"the base value {nominal:g} is outside the range [{lo:g}, {hi:g}] "
                            f"of dispersions.{i}, which replaces it in every run{keeps}"))
    return out


def campaign_warning_lines(c, source: str, overrides: typing.Sequence[str] = ()) -> list[str]:
    """``campaign_warnings`` as lines naming the file, the key and its line (or the ``--set``
    item); ``source`` is the campaign file."""
    warnings = campaign_warnings(c)
    if not warnings:
        return []
    try:
        _, text = read_yaml(source)
    except ConfigError:
        text = None
    return str(config_error(warnings, source, text, overrides)).splitlines()
