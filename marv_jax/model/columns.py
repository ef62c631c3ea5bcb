"""The rows of a campaign: run statuses and metric columns (docs/model.md §10, §10a).

JAX-free, so that the store and the analysis (``results``, ``check``, ``report``) read rows
without starting JAX; ``metrics`` computes the values.
"""

import enum

from marv_jax.model.types import (
    SIGNAL_UNITS,
    RequirementReduce,
    RequirementSignal,
    RequirementWindow,
    requirement_unit,
)


class Status(enum.StrEnum):
    """How a run ended (docs/model.md §10a). A ``str`` enum: a member equals its name in the rows'
    ``status`` column (``Status.OK == "ok"``); ``code`` is its int32 code in the scan's carry."""

    OK = "ok"
    NONFINITE = "nonfinite"
    SINGULAR_ATTITUDE = "singular_attitude"
    BELOW_GROUND = "below_ground"
    MASS_PAST_STROKE = "mass_past_stroke"
    TRIGGER_NOT_REACHED = "trigger_not_reached"
    NOT_SETTLED = "not_settled"
    DIVERGED = "diverged"

    @property
    def code(self) -> int:
        """The status's int32 code in the scan (its position in the declaration)."""
        return STATUS_NAMES.index(self.value)

    @classmethod
    def from_code(cls, code: int) -> "Status":
        """The status of a scan's int32 code."""
        return cls(STATUS_NAMES[int(code)])

    @property
    def fatal(self) -> bool:
        """Terminal failures freeze the run at its last good state and override a non-terminal
        status recorded before them (a mass past its stroke that goes on to lose roll control is
        diverged)."""
        return self in (Status.NONFINITE, Status.SINGULAR_ATTITUDE, Status.BELOW_GROUND,
                        Status.DIVERGED)


STATUS_NAMES = tuple(s.value for s in Status)  # the codes' order
STATUS = {name: i for i, name in enumerate(STATUS_NAMES)}  # name → code
FATAL = tuple(s.value for s in Status if s.fatal)
ONSET_CAUSES = ("none", "tracking", "rate_limit")
# capture: the onset fell in the hand-over window [0, capture_end_s) (docs/model.md §10a)
ONSET_PHASES = ("none", "capture", "before_command", "after_command")

METRIC_COLUMNS = (
    "overshoot_deg", "overshoot_pct", "rise_time_s", "settling_time_s", "steady_state_error_deg",
    "final_error_deg", "max_tracking_error_deg", "peak_mass_offset_m", "peak_mass_rate_mps",
    "saturation_time_s", "rate_limit_time_s", "max_alpha_deg", "max_beta_deg", "max_q_pa",
    "min_alt_m", "command_time_s", "status_time_s", "onset_s", "peak_mass_force_n",
    "peak_mass_power_w", "drive_limit_time_s", "capture_end_s",
    "handover_q_pa", "handover_roll_rate_dps",
)
# Summaries of the air a run met (inputs for the sensitivity ranking, not statistics).
AIR_COLUMNS = ("max_wind_mps", "wind_at_command_mps", "wind_dir_at_command_deg")
# The user requirements' values (docs/model.md §10b) in a run's metrics dict: name → value,
# each a row column of its own after these (the campaign's ``requirements:`` names them).
REQUIREMENTS_KEY = "requirements"
# Per-run labels derived on the host from ``onset_cause_code`` and the times (string columns).
LABEL_COLUMNS = ("onset_phase", "onset_cause")

# Metrics whose requirement is an upper bound (a tolerance bound, ``marv check``'s ``max``). The
# others are not: ``min_alt_m`` is bounded below, ``command_time_s`` is when the trigger fired (a
# condition of the run, not a performance), the failure and onset times are NaN when healthy.
UPPER_BOUNDED = (
    "overshoot_deg", "overshoot_pct", "rise_time_s", "settling_time_s", "steady_state_error_deg",
    "final_error_deg", "max_tracking_error_deg", "peak_mass_offset_m", "peak_mass_rate_mps",
    "saturation_time_s", "rate_limit_time_s", "max_alpha_deg", "max_beta_deg", "max_q_pa",
    "peak_mass_force_n", "peak_mass_power_w", "drive_limit_time_s",
)
# How a figure names a metric: what it is, with its unit (docs/model.md §10).
METRIC_LABELS = {
    "overshoot_deg": "peak overshoot of the roll [deg]",
    "overshoot_pct": "peak overshoot of the roll [% of the roll step]",
    "rise_time_s": "rise time, 10–90 % [s]",
    "settling_time_s": "settling time, 2 % band [s]",
    "steady_state_error_deg": "steady-state roll error [deg]",
    "final_error_deg": "final roll error [deg]",
    "max_tracking_error_deg": "largest tracking error |γ − γ̄| [deg]",
    "peak_mass_offset_m": "peak moving-mass offset [m]",
    "peak_mass_rate_mps": "peak moving-mass rate [m/s]",
    "saturation_time_s": "time at the mass-offset limit [s]",
    "rate_limit_time_s": "time at the mass-rate limit [s]",
    "max_alpha_deg": "largest angle of attack [deg]",
    "max_beta_deg": "largest sideslip angle [deg]",
    "max_q_pa": "largest dynamic pressure [Pa]",
    "min_alt_m": "lowest altitude [m]",
    "command_time_s": "time of the roll command [s]",
    "peak_mass_force_n": "peak force of the mass's drive [N]",
    "peak_mass_power_w": "peak power of the mass's drive [W]",
    "drive_limit_time_s": "time at the drive's force or power limit [s]",
    "capture_end_s": "end of the hand-over window (the capture phase) [s]",
    "handover_q_pa": "dynamic pressure at the hand-over (t = 0) [Pa]",
    "handover_roll_rate_dps": "Euler roll rate at the hand-over (t = 0) [deg/s]",
}


# How a requirement's column reads (docs/model.md §10b), from its entry as the manifest records
# it (name, signal, reduce, window, threshold): the store and the analysis read these.
_REDUCE_WORDS = {RequirementReduce.MAX_ABS: "largest magnitude of {s}",
                 RequirementReduce.MAX: "largest {s}",
                 RequirementReduce.MIN: "smallest {s}", RequirementReduce.MEAN: "mean {s}",
                 RequirementReduce.INTEGRAL: "integral of {s}",
                 RequirementReduce.TIME_ABOVE: "time with {s} above {t}"}
_UNIT_WORDS = {"deg": "deg", "dps": "deg/s", "m": "m", "mps": "m/s", "n": "N", "w": "W",
               "pa": "Pa", "s": "s", "": ""}


def requirement_upper_bounded(entry: dict) -> bool:
    """Whether a requirement's column is bounded above as a requirement (every reduction
    but ``min``), like ``UPPER_BOUNDED``."""
    return RequirementReduce(entry["reduce"]).upper_bounded


def requirement_label(entry: dict) -> str:
    """A requirement's column in words, with its window and unit: 'largest magnitude of beta
    after the command [deg]' (no '|': it is a cell of a Markdown table)."""
    signal = RequirementSignal(entry["signal"])
    reduce = RequirementReduce(entry["reduce"])
    unit = SIGNAL_UNITS[signal][1]
    threshold = entry.get("threshold")
    t = f"{threshold:g} {_UNIT_WORDS.get(unit, unit)}".strip() if threshold is not None else ""
    words = _REDUCE_WORDS[reduce].format(s=signal.value.replace("_", " "), t=t)
    window = entry.get("window", "whole")
    if isinstance(window, dict):
        words += f" from {window.get('from_s', 0):g} s to {window.get('to_s', 0):g} s"
    else:
        words += {RequirementWindow.BEFORE_COMMAND: " before the command",
                  RequirementWindow.AFTER_COMMAND: " after the command"}.get(
                      RequirementWindow(window), "")
    out_unit = requirement_unit(signal, reduce)
    out_unit = {"deg_s": "deg·s", "dps_s": "deg", "m_s": "m·s", "mps_s": "m", "n_s": "N·s",
                "w_s": "J", "pa_s": "Pa·s"}.get(out_unit, _UNIT_WORDS.get(out_unit, out_unit))
    return f"{words} [{out_unit}]" if out_unit else words
