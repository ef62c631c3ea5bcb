"""Plots (matplotlib, headless) of single runs; campaign statistics plots live beside them."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402


def plot_trajectory(df: pd.DataFrame, path, title: str = "") -> None:
    """Main signals of one run: roll and its reference, tracking error, mass, α/β, q, altitude."""
    fig, ax = plt.subplots(3, 2, figsize=(11, 9), sharex=True)
    t = df["t_s"]
    ax[0, 0].plot(t, df["roll_deg"], label="roll γ")
    ax[0, 0].plot(t, df["roll_ref_deg"], "--", label="reference γ̄")
    ax[0, 0].plot(t, df["roll_cmd_deg"], ":", label="command")
    ax[0, 0].set_ylabel("roll [deg]")
    ax[0, 0].legend(loc="best", fontsize=8)
    ax[0, 1].plot(t, df["roll_deg"] - df["roll_cmd_deg"])
    ax[0, 1].set_ylabel("γ − γ_c [deg]")
    ax[1, 0].plot(t, df["mass_z_m"], label="r (z)")
    ax[1, 0].plot(t, df["mass_cmd_z_m"], ":", label="r_c")
    ax[1, 0].plot(t, df["mass_y_m"], label="q (y)")
    ax[1, 0].set_ylabel("mass position [m]")
    ax[1, 0].legend(loc="best", fontsize=8)
    ax[1, 1].plot(t, df["alpha_deg"], label="α")
    ax[1, 1].plot(t, df["beta_deg"], label="β")
    ax[1, 1].set_ylabel("[deg]")
    ax[1, 1].legend(loc="best", fontsize=8)
    ax[2, 0].plot(t, df["q_pa"] / 1e3)
    ax[2, 0].set_ylabel("q [kPa]")
    ax[2, 1].plot(t, df["alt_m"] / 1e3)
    ax[2, 1].set_ylabel("altitude [km]")
    for a in ax[-1]:
        a.set_xlabel("t [s]")
    for a in ax.flat:
        a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
