"""Named scenario variants (a scenario file's ``cases:``) run one by one with full histories.

This is how the paper's cases are reproduced (``campaigns/paper_*.yaml``): each case is one
deterministic run (``engine.problem.fly_scenario``); the controller keeps the base scenario's
nominal model. One jitted function serves every case whose static structure is the same (only
leaves differ: no recompile).

``python -m marv_jax.studies.cases FILE... [--controllers tlc,pd] [--out DIR]`` prints the
metrics table (Markdown) that the README shows.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from marv_jax.engine.problem import fly_scenario
from marv_jax.model import metrics, simulate, types
from marv_jax.model.types import ControllerKind
from marv_jax.numerics.integrate import history_times, integrate
from marv_jax.scenario import config

TABLE_COLUMNS = ("overshoot_deg", "overshoot_pct", "rise_time_s", "settling_time_s",
                 "steady_state_error_deg", "peak_mass_offset_m", "peak_mass_rate_mps",
                 "saturation_time_s", "rate_limit_time_s", "command_time_s")


def _design_model_field(p: types.Params, x, t, g_f):
    """Paper eq. (19) with f_f ≡ 0 and an ideal actuator: γ̈ = g_f r_c, g_f frozen."""
    from marv_jax.model import tlc
    from marv_jax.model.command import raw_command_rad

    gamma, gamma_dot, ctrl = x[0], x[1], x[2:]
    u = raw_command_rad(p.command, t, p.command.time_s, p.initial.roll_rad)
    ref, d_ctrl = simulate.reference(p, ctrl, u)
    if p.controller.kind == ControllerKind.PD:
        r_c = tlc.pd_command_m(p.controller, p.model, ref, gamma, gamma_dot, t)
    else:
        zero = jnp.zeros_like(gamma)
        coupling = tlc.Coupling(zero, zero, zero, zero, zero, zero)
        r_c = tlc.tlc_command_m(p.controller, coupling, g_f, ref, gamma, gamma_dot, t)
    return jnp.concatenate([jnp.stack([gamma_dot, g_f * r_c]), d_ctrl]), (gamma, ref.gamma)


@jax.jit
def _design_model(p: types.Params):
    from marv_jax.model import atmosphere, tlc
    from marv_jax.model.dynamics import lift_to_3, mass_position_body
    from marv_jax.model.kinematics import dcm_ground_to_body

    x0 = simulate.initial_state(p)
    air = atmosphere.us76(x0.pos_g_m[1])
    _, g_f = tlc.nominal_roll_model(
        p.model, x0.euler_rad, x0.omega_radps, dcm_ground_to_body(x0.euler_rad) @ x0.vel_g_mps,
        air[0], mass_position_body(p.model.vehicle, x0.mass_pos_m), lift_to_3(x0.mass_vel_mps),
        sound_mps=air[3])
    y0 = jnp.concatenate([jnp.stack([x0.euler_rad[2], x0.omega_radps[0]]), x0.ctrl])
    _, _, _, hist = integrate(_design_model_field, None, p, y0, g_f, dt=p.dt_s,
                              n_steps=p.n_steps, save_every=1)
    return hist[1], g_f


def design_model_run(sc) -> dict:
    """The scenario's controller and command on the paper's design model (eq. 19: the roll
    channel alone, f_f ≡ 0, d_s ignored, ideal actuator, g_f frozen at the initial condition):
    what the paper's controller does when authority is unlimited. Time-triggered commands only.
    """
    from marv_jax.model.command import final_value_rad

    if sc.command.trigger != "time":
        raise ValueError("the design model needs a time-triggered command")
    if sc.controller.kind == ControllerKind.PLUGIN:  # its eq. (19) is the built-ins' (TLC, PD)
        raise config.ConfigError("the design model runs the built-in laws only, not "
                                 f"controller.kind: plugin ({sc.controller.entry})")
    p = config.to_params(sc)
    (roll, ref), g_f = _design_model(p)
    t = history_times(p.n_steps, p.dt_s, 1)
    row = metrics.from_history(t, np.asarray(roll), np.asarray(ref), t_cmd_s=sc.command.time_s,
                               roll0_rad=float(p.initial.roll_rad),
                               roll_final_rad=float(final_value_rad(p.command)),
                               t_end_s=p.n_steps * p.dt_s)
    row["g_f"] = float(g_f)
    return row


def run_cases(path, overrides=None, controllers=None):
    """Every case of ``path`` (and for each controller kind in ``controllers``, if given) →
    (metrics DataFrame, {label: trajectory DataFrame})."""
    rows, trajectories = [], {}
    for ctrl in controllers or [None]:
        extra = [f"controller.kind={ctrl}"] if ctrl else []
        for name, sc, nominal in config.load_cases(path, list(overrides or []) + extra):
            row, df = fly_scenario(sc, nominal)
            label = name if ctrl is None else f"{name}/{ctrl}"
            rows.append({"file": Path(path).stem, "case": name,
                         "controller": sc.controller.kind, **row})
            trajectories[label] = df
    return pd.DataFrame(rows), trajectories


def markdown_table(df: pd.DataFrame) -> str:
    cols = ["file", "case", "controller", "status", *TABLE_COLUMNS]
    head = "| " + " | ".join(cols) + " |"
    sep = "|" + "---|" * len(cols)
    lines = [head, sep]
    for _, r in df[cols].iterrows():
        cells = []
        for c in cols:
            v = r[c]
            cells.append(f"{v:.4g}" if isinstance(v, float) else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m marv_jax.studies.cases", description=__doc__)
    ap.add_argument("files", nargs="+")
    ap.add_argument("--controllers", default="", help="e.g. tlc,pd (default: as in each file)")
    ap.add_argument("--set", action="append", default=[], metavar="PATH=VALUE")
    ap.add_argument("--out", help="write cases.csv and overlay plots here")
    args = ap.parse_args(argv)
    ctrls = [c for c in args.controllers.split(",") if c] or None
    frames = []
    for f in args.files:
        df, trajs = run_cases(f, args.set, ctrls)
        frames.append(df)
        if args.out:
            from marv_jax.analysis import run_plots
            from marv_jax.store import io

            out = Path(args.out) / Path(f).stem
            io.write_text(out / "cases.csv", df.to_csv(index=False))
            out.mkdir(parents=True, exist_ok=True)
            run_plots.plot_case_overlay(trajs, out / "overlay.png", title=Path(f).stem)
    print(markdown_table(pd.concat(frames, ignore_index=True)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
