"""Figures of single runs (``marv simulate``, the paper's cases): the trajectory panels of one
flight and the overlay of several cases."""

from __future__ import annotations

import math
import sys

import matplotlib

if "ipykernel" not in sys.modules:  # files from the command line; a notebook keeps its backend
    matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from marv_jax.analysis.markdown import format_number  # noqa: E402
from marv_jax.analysis.plots import finish_figure  # noqa: E402

WIND_COLUMNS = ("wind_x_mps", "wind_y_mps", "wind_z_mps")
TURBULENCE_COLUMNS = ("turb_u_mps", "turb_v_mps", "turb_w_mps")
STROKE_M = 0.55  # actuator.r_stop_m by default: the physical stroke of the moving mass
STROKE_COLUMNS = ("stroke_m", "r_stop_m")  # a trajectory frame may carry its own stroke


def _spans(t: np.ndarray, mask: np.ndarray) -> list[tuple[float, float]]:
    """(start, width) of each run of True in ``mask``, widened by half a sample on each side
    (so that a single clipped sample still shows)."""
    if not mask.any():
        return []
    half = 0.5 * float(np.median(np.diff(t))) if t.size > 1 else 0.5
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, stops = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1
    return [(t[a] - half, t[b] - t[a] + 2 * half) for a, b in zip(starts, stops, strict=True)]


def _command_time(df: pd.DataFrame) -> float:
    """The first sample where the roll command moves (NaN when it never does)."""
    cmd = df["roll_cmd_deg"].to_numpy(dtype=float)
    moved = np.nonzero(np.abs(cmd - cmd[0]) > 1e-12)[0]
    return float(df["t_s"].to_numpy()[moved[0]]) if moved.size else math.nan


def plot_trajectory(df: pd.DataFrame, path=None, title: str = "", *,
                    stroke_m: float = STROKE_M):
    """Main signals of one run: roll, its reference and command; tracking error γ − γ̄; mass
    position; α/β; q; altitude; and, when the frame has them (``io.trajectory_frame``), the
    total wind (ground axes) and the turbulence u, v, w. Returns the figure (saved and closed
    when ``path``).

    The mass panel shows r and r_c clipped to the stroke ±``stroke_m`` (a ``stroke_m`` or
    ``r_stop_m`` column of ``df`` takes precedence), with the stretches where r_c was clipped
    shaded: a run that loses control commands r_c of hundreds of metres, which would flatten
    the rest of the plot.
    """
    for col in STROKE_COLUMNS:
        if col in df.columns and np.isfinite(df[col].to_numpy(dtype=float)).any():
            stroke_m = float(np.nanmax(np.abs(df[col].to_numpy(dtype=float))))
            break
    windy = all(c in df.columns for c in WIND_COLUMNS + TURBULENCE_COLUMNS)
    rows = 4 if windy else 3
    fig, ax = plt.subplots(rows, 2, figsize=(11, 2.9 * rows + 0.4), sharex=True)
    t = df["t_s"].to_numpy(dtype=float)
    t_cmd = _command_time(df)
    ax[0, 0].plot(t, df["roll_deg"], label="roll γ")
    ax[0, 0].plot(t, df["roll_ref_deg"], "--", label="reference γ̄")
    ax[0, 0].plot(t, df["roll_cmd_deg"], ":", label="command γ_c")
    ax[0, 0].set_ylabel("roll [deg]")
    track = (df["roll_deg"] - df["roll_ref_deg"]).to_numpy(dtype=float)
    after = t >= t_cmd if np.isfinite(t_cmd) else np.zeros(t.shape, bool)
    peak = float(np.nanmax(np.abs(track[after]))) if after.any() else math.nan
    ax[0, 1].plot(t, track, color="C0",
                  label=f"max |γ − γ̄| after t_c: {format_number(peak)}°")
    ax[0, 1].axhline(0.0, color="k", lw=0.6)
    ax[0, 1].set_ylabel("tracking error γ − γ̄ [deg]\n(max_tracking_error_deg)")
    for a in ax[0]:
        if np.isfinite(t_cmd):
            a.axvline(t_cmd, color="0.4", ls="-.", lw=0.8, label=f"t_c = {t_cmd:.3g} s")
        a.legend(loc="best", fontsize=7)

    m = ax[1, 0]
    r = df["mass_z_m"].to_numpy(dtype=float)
    rc = df["mass_cmd_z_m"].to_numpy(dtype=float)
    q = df["mass_y_m"].to_numpy(dtype=float)
    clipped = ~(np.abs(rc) <= stroke_m)  # NaN counts as clipped
    r_out = ~(np.abs(r) <= stroke_m)
    m.plot(t, np.clip(r, -stroke_m, stroke_m), label="r (z)")
    m.plot(t, np.clip(rc, -stroke_m, stroke_m), ":", label="r_c")
    m.plot(t, np.clip(q, -stroke_m, stroke_m), label="q (y)")
    if clipped.any() or r_out.any() or (np.abs(q) > stroke_m).any():
        for s in (-stroke_m, stroke_m):
            m.axhline(s, color="k", ls="--", lw=0.7,
                      label=f"stroke ±{stroke_m:g} m" if s > 0 else None)
        m.set_ylim(-1.15 * stroke_m, 2.0 * stroke_m)  # headroom above for the legend
    spans = _spans(t, clipped)
    if spans:
        finite = np.abs(rc[np.isfinite(rc)])
        worst = f" (max |r_c| {format_number(float(finite.max()))} m)" if finite.size else ""
        m.broken_barh(spans, (0, 1), transform=m.get_xaxis_transform(), color="C3",
                      alpha=0.15, label=f"r_c clipped to the stroke{worst}")
    if r_out.any():
        m.plot(t[r_out], np.clip(r[r_out], -stroke_m, stroke_m), "x", color="C3", ms=3,
               label="r past the stroke (clipped)")
    m.set_ylabel("mass position [m]")
    m.legend(loc="upper center" if spans or r_out.any() else "best", fontsize=7, ncol=2,
             framealpha=0.9)

    ax[1, 1].plot(t, df["alpha_deg"], label="α")
    ax[1, 1].plot(t, df["beta_deg"], label="β")
    ax[1, 1].set_ylabel("[deg]")
    ax[1, 1].legend(loc="best", fontsize=7)
    ax[2, 0].plot(t, df["q_pa"] / 1e3)
    ax[2, 0].set_ylabel("q [kPa]")
    ax[2, 1].plot(t, df["alt_m"] / 1e3)
    ax[2, 1].set_ylabel("altitude [km]")
    if windy:
        for a, cols, names, ylabel in (
                (ax[3, 0], WIND_COLUMNS, ("w_x", "w_y", "w_z"), "total wind, ground axes [m/s]"),
                (ax[3, 1], TURBULENCE_COLUMNS, ("u", "v", "w"), "turbulence [m/s]")):
            calm = True
            for c, name in zip(cols, names, strict=True):
                v = df[c].to_numpy(dtype=float)
                calm &= not np.any(np.abs(v) > 0)
                a.plot(t, v, lw=1.0, label=name)
            a.set_ylabel(ylabel)
            a.legend(loc="best", fontsize=7, ncol=3)
            if calm:
                a.text(0.5, 0.75, "none (zero throughout)", transform=a.transAxes, ha="center",
                       va="center", fontsize=9, color="0.4")
    for a in ax[-1]:
        a.set_xlabel("t [s]")
    for a in ax.flat:
        a.grid(alpha=0.3)
    fig.suptitle(title)
    return finish_figure(fig, path)


def plot_case_overlay(trajectories: dict[str, pd.DataFrame], path, title: str = "",
                      window_s: float = 8.0) -> None:
    """Roll response and tracking error γ − γ̄ of several cases overlaid (paper Figs. 3–8).

    Time is measured from each case's command time (its first sample where the command moves),
    so cases triggered at different times line up; ``window_s`` seconds are shown.
    """
    fig, ax = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for label, df in trajectories.items():
        cmd = df["roll_cmd_deg"].to_numpy()
        moved = np.nonzero(np.abs(cmd - cmd[0]) > 1e-12)[0]
        t0 = df["t_s"].to_numpy()[moved[0] - 1] if moved.size and moved[0] > 0 else 0.0
        t = df["t_s"].to_numpy() - t0
        keep = (t >= -0.2) & (t <= window_s)
        ax[0].plot(t[keep], df["roll_deg"].to_numpy()[keep], lw=1, label=label)
        ax[1].plot(t[keep], (df["roll_deg"] - df["roll_ref_deg"]).to_numpy()[keep], lw=1)
    ax[0].set_ylabel("roll γ [deg]")
    ax[1].set_ylabel("tracking error γ − γ̄ [deg]")
    ax[1].set_xlabel("time from command [s]")
    if len(trajectories) <= 12:
        ax[0].legend(fontsize=7, ncol=2)
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
