"""A file → a validated ``Scenario`` or ``Campaign``: read, the ``--set`` overrides applied,
validated by the schema, then by the checks that need several keys; every problem a ConfigError
naming the file, the key and its line (or the ``--set`` item)."""

from __future__ import annotations

import typing
from pathlib import Path

import pydantic
from pydantic import BaseModel

from marv_jax.scenario.config.aero_tables import resolve_table_path
from marv_jax.scenario.config.campaign import Campaign
from marv_jax.scenario.config.campaign_checks import (
    check_campaign,
    grid_problems,
    histories_metric_problems,
    support_problems,
)
from marv_jax.scenario.config.checks import scenario_problems
from marv_jax.scenario.config.dispersions import DISTRIBUTIONS, clean_loc
from marv_jax.scenario.config.errors import (
    ConfigError,
    config_error,
    error_message,
    format_validation_error,
)
from marv_jax.scenario.config.schema import Scenario
from marv_jax.scenario.config.yamlio import apply_overrides, read_yaml


def validate(model: type[BaseModel], data: dict, source: str, text: str | None = None,
             overrides: typing.Sequence[str] = ()):
    """``model`` from ``data``; ConfigError names the file, key and line — or the ``--set``
    item of ``overrides`` that set the key."""
    try:
        out = model.model_validate(data)
    except pydantic.ValidationError as err:
        raise ConfigError(format_validation_error(err, source, text, overrides,
                                                  model)) from None
    if isinstance(out, Scenario) and (problems := scenario_problems(out)):
        raise config_error(problems, source, text, overrides)
    return out


def load_scenario(path: str | Path, overrides: list[str] | None = None):
    """Read, override and validate a scenario file → ``Scenario``. A relative ``aero.table``
    (in the file or a ``--set``) is relative to the file's directory.

    A top-level ``cases:`` list (see :func:`load_cases`) is ignored here: this is the base.
    """
    data, text = read_yaml(path)
    data.pop("cases", None)
    data = apply_overrides(data, overrides or [])
    data = resolve_table_path(data, Path(path).resolve().parent)
    return validate(Scenario, data, str(path), text, overrides or ())


def campaign_from_dict(data: dict, source: str = "<campaign>", text: str | None = None,
                       overrides: typing.Sequence[str] = ()):
    """Validate a raw campaign mapping → ``Campaign`` (ConfigError names file/key/line, or the
    ``--set`` item of ``overrides`` that set the key)."""
    try:
        c = Campaign.model_validate(data)
    except pydantic.ValidationError as err:
        problems = []
        for e in err.errors():
            loc = clean_loc(tuple(e["loc"]))
            if e["type"] in ("union_tag_invalid", "union_tag_not_found"):
                loc = loc + ("dist",) if e["type"] == "union_tag_invalid" else loc
                msg = (f"unknown distribution {e['input'].get('dist')!r} (one of "
                       f"{', '.join(DISTRIBUTIONS)})" if e["type"] == "union_tag_invalid"
                       else f"missing 'dist' (one of {', '.join(DISTRIBUTIONS)})")
            else:
                msg = error_message(Campaign, e, loc)
            problems.append((loc, msg))
        raise config_error(problems, source, text, overrides) from None
    problems = (scenario_problems(c) + check_campaign(c) + grid_problems(c)
                + histories_metric_problems(c))
    problems = problems or support_problems(data, c)
    if problems:
        raise config_error(problems, source, text, overrides)
    return c


def load_campaign(path: str | Path, overrides: list[str] | None = None):
    """Read, override (``--set`` semantics of ``load_scenario``) and validate a campaign file."""
    data, text = read_yaml(path)
    data = apply_overrides(data, overrides or [])
    data = resolve_table_path(data, Path(path).resolve().parent)
    return campaign_from_dict(data, str(path), text, overrides or ())


def is_campaign_file(path: str | Path) -> bool:
    """Whether a YAML file looks like a campaign (has ``dispersions`` or ``samples``)."""
    data, _ = read_yaml(path)
    return "dispersions" in data or "samples" in data
