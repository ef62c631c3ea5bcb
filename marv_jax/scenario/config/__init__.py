"""Scenario configuration: the YAML boundary (model.md §8 of the guidelines: parse once,
validate, convert to parameters).

The schema is generated from the parameter dataclasses, so every scalar the model has is a YAML
key under the same section and name, with two unit rules at the boundary: a parameter ``*_rad``
is ``*_deg`` in YAML and ``*_radps`` is ``*_dps``. Static switches (enums, on/off) become
``Literal``/``bool`` fields. Unknown keys are errors. ``sim.duration_s`` and ``sim.dt_s`` set the
(static) step count. JAX-free at import (``to_params`` and ``sample_key_data`` import it).

One concept a module. Each imports only modules above it in this list, never this package
(``tests/test_layout.py`` checks this order and fails on a circle)::

    plugins          autopilot plug-ins: load_autopilot (controller.entry), the protocol's
                     and the gains' checks (plugin_problems), gains_params
    units            paths and units: SECTIONS, yaml_name, scalar_paths, nominal_value,
                     UNIT_SLIPS and unit_slip                            ← plugins
    errors           ConfigError, config_error (file, key, line or --set item), the hints
                     (did_you_mean, known_keys, error_message)              ← units
    yamlio           read_yaml (UTF-8, duplicate keys), apply_overrides (--set),
                     run_overrides (--samples, --chunk-size as overrides)  ← errors
    requirements     the user metrics' entries (RequirementConfig), their list's checks
                     (requirement_problems), requirement_columns          ← errors
    aero_tables      the aerodynamic table files: read_table (checked), write_table,
                     file_sha256, TableFile (the key aero.table), resolve_table_path
    schema           the scenario's pydantic models (Scenario), the domains (POSITIVE, …),
                     resolved_dict                   ← units, requirements, aero_tables
    dispersions      a campaign's dispersion entries and their maps (inverse CDF, slope,
                     range)                                                ← units, errors
    checks           the scenario's checks of several keys (scenario_problems, …)
                                                      ← units, dispersions, requirements
    campaign         the campaign's schema (Campaign, SamplerKind, Precision, grid_cells)
                                                                            ← schema, dispersions
    campaign_checks  a campaign against its scenario (check_campaign, grid_problems,
                     support_problems) and its warnings                     ← all of the above
    load             a file → a validated Scenario or Campaign (validate, load_scenario,
                     load_campaign)                                         ← all but units
    cases            a scenario file's ``cases:`` (load_cases)
                                            ← errors, yamlio, aero_tables, schema, load
    params           validated scenario → Params: YAML → SI of a scenario (to_params) and
                     each dispersed path's factor (param_attr_path, applied to a batch by
                     engine.problem.Problem.leaves)
                                  ← units, errors, aero_tables, schema, dispersions

The circle a split by the old file's sections makes is avoided so: the dispersion's range,
which the scenario's checks need, sits below them (``dispersions``), not in the campaign; the key
location of an error message (``yaml_line``) is the errors', so reading YAML (``yamlio``)
imports the errors and not the reverse; and loading (``load``) is above both the schema and
every check, so the checks never import a loader.

This package's names below are the public API (``config.X``, ``from … config import X``).
"""

from __future__ import annotations

from marv_jax.model.types import MassAxisCommand, MassCommand
from marv_jax.scenario.config.aero_tables import (
    TableFile,
    file_sha256,
    read_table,
    resolve_table_path,
    write_table,
)
from marv_jax.scenario.config.campaign import (
    PRECISIONS,
    SAMPLERS,
    Campaign,
    HistoriesConfig,
    OutputsConfig,
    Precision,
    SamplerKind,
    grid_cells,
)
from marv_jax.scenario.config.campaign_checks import (
    campaign_warning_lines,
    campaign_warnings,
    check_campaign,
    grid_problems,
    histories_lower_is_worse,
    histories_metric_problems,
    support_problems,
)
from marv_jax.scenario.config.cases import CaseConfig, case_difference, has_cases, load_cases
from marv_jax.scenario.config.checks import (
    GRID_TIMED,
    flight_computer_problems,
    handover_problems,
    hardware_problems,
    ins_problems,
    scenario_problems,
    timing_problem,
)
from marv_jax.scenario.config.dispersions import (
    DISTRIBUTIONS,
    ChoiceDispersion,
    Dispersion,
    FixedDispersion,
    GridDispersion,
    NormalDispersion,
    RelativeDispersion,
    UniformDispersion,
)
from marv_jax.scenario.config.errors import (
    ConfigError,
    config_error,
    did_you_mean,
    error_message,
    format_validation_error,
    known_keys,
    yaml_line,
)
from marv_jax.scenario.config.load import (
    campaign_from_dict,
    is_campaign_file,
    load_campaign,
    load_scenario,
    validate,
)
from marv_jax.scenario.config.params import (
    drive_limits_needed,
    max_delay_steps,
    param_attr_path,
    sample_key_data,
    sensors_on,
    servo_hardware_needed,
    to_params,
    unsteady_aero_needed,
    with_leaf,
)
from marv_jax.scenario.config.plugins import (
    ENTRY_POINT_GROUP,
    PluginError,
    load_autopilot,
    plugin_problems,
    protocol_problem,
)
from marv_jax.scenario.config.requirements import (
    NAMED_WINDOWS,
    RESERVED_COLUMNS,
    RequirementConfig,
    SpanWindow,
    requirement_columns,
    requirement_problems,
)
from marv_jax.scenario.config.schema import (
    DRIVE_LIMIT_PATHS,
    MAY_BE_INFINITE,
    NON_NEGATIVE,
    POSITIVE,
    SERVO_HARDWARE_PATHS,
    AirNormalsConfig,
    EnvironmentConfig,
    Scenario,
    SimConfig,
    resolved_dict,
)
from marv_jax.scenario.config.units import (
    SECTIONS,
    UNIT_SLIPS,
    UnitSlip,
    nominal_value,
    scalar_paths,
    unit_slip,
    yaml_name,
)
from marv_jax.scenario.config.yamlio import apply_overrides, decode_utf8, read_yaml, run_overrides

__all__ = [
    # paths and units
    "SECTIONS", "yaml_name", "scalar_paths", "nominal_value", "UnitSlip", "UNIT_SLIPS",
    "unit_slip",
    # errors
    "ConfigError", "config_error", "yaml_line", "known_keys", "did_you_mean", "error_message",
    "format_validation_error",
    # reading YAML
    "decode_utf8", "read_yaml", "apply_overrides", "run_overrides",
    # requirements (user metrics)
    "RequirementConfig", "SpanWindow", "RESERVED_COLUMNS", "NAMED_WINDOWS", "requirement_columns",
    "requirement_problems",
    # aerodynamic tables
    "TableFile", "read_table", "write_table", "file_sha256", "resolve_table_path",
    # the scenario's schema
    "Scenario", "SimConfig", "EnvironmentConfig", "AirNormalsConfig", "MassAxisCommand",
    "MassCommand", "POSITIVE", "NON_NEGATIVE", "MAY_BE_INFINITE", "DRIVE_LIMIT_PATHS",
    "SERVO_HARDWARE_PATHS",
    "resolved_dict",
    # dispersions
    "Dispersion", "UniformDispersion", "NormalDispersion", "RelativeDispersion",
    "ChoiceDispersion", "GridDispersion", "FixedDispersion", "DISTRIBUTIONS",
    # the scenario's checks
    "GRID_TIMED", "scenario_problems", "handover_problems", "hardware_problems",
    "timing_problem", "flight_computer_problems", "ins_problems",
    # autopilot plug-ins (docs/autopilot.md)
    "ENTRY_POINT_GROUP", "PluginError", "load_autopilot", "protocol_problem", "plugin_problems",
    # the campaign
    "Campaign", "HistoriesConfig", "OutputsConfig", "SamplerKind", "Precision", "SAMPLERS",
    "PRECISIONS", "grid_cells", "check_campaign", "histories_lower_is_worse",
    "histories_metric_problems", "grid_problems", "support_problems",
    "campaign_warnings", "campaign_warning_lines",
    # loading
    "validate", "load_scenario", "campaign_from_dict", "load_campaign", "is_campaign_file",
    # cases
    "CaseConfig", "has_cases", "case_difference", "load_cases",
    # parameters
    "to_params", "sample_key_data", "param_attr_path", "with_leaf", "sensors_on",
    "max_delay_steps", "unsteady_aero_needed", "drive_limits_needed",
    "servo_hardware_needed",
]
