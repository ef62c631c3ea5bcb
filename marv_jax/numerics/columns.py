"""The rows of a campaign: run statuses and metric columns (docs/model.md §10, §10a).

JAX-free, so that the store and the analysis (``results``, ``check``, ``report``) read rows
without starting JAX; ``metrics`` computes the values and re-exports these names.
"""

STATUS_NAMES = ("ok", "nonfinite", "singular_attitude", "below_ground", "mass_past_stroke",
                "trigger_not_reached", "not_settled", "diverged")
STATUS = {name: i for i, name in enumerate(STATUS_NAMES)}
# Terminal failures freeze the run at its last good state and override a non-terminal status
# recorded before them (a mass past its stroke that goes on to lose roll control is diverged).
FATAL = ("nonfinite", "singular_attitude", "below_ground", "diverged")
ONSET_CAUSES = ("none", "tracking", "rate_limit")
ONSET_PHASES = ("none", "before_command", "after_command")

METRIC_COLUMNS = (
    "overshoot_deg", "overshoot_pct", "rise_time_s", "settling_time_s", "steady_state_error_deg",
    "final_error_deg", "max_tracking_error_deg", "peak_mass_offset_m", "peak_mass_rate_mps",
    "saturation_time_s", "rate_limit_time_s", "max_alpha_deg", "max_beta_deg", "max_q_pa",
    "min_alt_m", "command_time_s", "status_time_s", "onset_s",
)
# Summaries of the air a run met (inputs for the sensitivity ranking, not statistics).
AIR_COLUMNS = ("max_wind_mps", "wind_at_command_mps", "wind_dir_at_command_deg")
# Per-run labels derived on the host from ``onset_cause_code`` and the times (string columns).
LABEL_COLUMNS = ("onset_phase", "onset_cause")
