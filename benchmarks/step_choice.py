"""The step each shipped campaign carries, chosen by ``marv converge`` (issue 30, item 2).

For every campaign of ``campaigns/`` (or those named), the same sample ids 0 … N−1 are run at
each candidate step the campaign accepts (``converge.accepted_dts``: dividing its duration, its
noise ticks and its flight computer's period into whole steps) and compared with the finest,
0.5 ms, under ``converge.DEFAULT_TOLERANCE``; the choice is the largest step that holds every
tolerance with every step between (``converge.largest_passing_dt``). A step that would integrate
the servo inaccurately (dt·2ζ_aω_a > 1, :data:`SERVO_ACCURACY`) is not a candidate: 48 samples
cannot see a status that changes once in 256 (as 4 ms did on the main job's physics when the
maxima were sampled), and RK4's error in the servo's decay there is 47 % a step.

    python -m benchmarks.step_choice                       # all campaigns, 64 samples
    python -m benchmarks.step_choice --samples 32 paper_continuous quickstart
    python -m benchmarks.step_choice --write               # and set each campaign's sim.dt_s

Writes ``benchmarks/step_choice.json`` (one entry per campaign: the choice, the steps tried, the
largest difference per metric at each, the statuses that changed) and prints a markdown table.
``--write`` rewrites the ``dt_s:`` of each campaign's ``sim:`` line to its choice (nothing else
in the file changes). tests/studies/test_converge.py checks that the shipped steps are the
recorded choices, and re-runs the main job's physics at its step against 0.5 ms.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "step_choice.json"
CANDIDATES = (0.0005, 0.001, 0.002, 0.004)
# A candidate must also integrate the servo accurately: dt·2ζ_aω_a ≤ 1, where RK4's step factor
# in the mass rate's decay is within 2 % of e^{−2ζ_aω_a dt} (0.375 against 0.368 at 1; at 4 ms
# with the default 300 rad/s, ζ 0.7 servo the product is 1.68 and the error 47 %: model/
# actuator.py, friction_accel_mps2). Taken at the largest 2ζ_aω_a of the campaign's samples.
SERVO_ACCURACY = 1.0
# The campaign a metric's maximum difference is reported for in the table (the rest: json).
_SHOWN = ("overshoot_pct", "max_tracking_error_deg", "peak_mass_rate_mps", "max_beta_deg",
          "max_wind_mps", "rate_limit_time_s")
_DT_LINE = re.compile(r"^(sim:\s*\{[^}]*\bdt_s:\s*)([0-9.eE+-]+)", re.M)


def campaigns(names: list[str]) -> list[Path]:
    """The campaign files named (stems or paths), or every ``campaigns/*.yaml``."""
    if not names:
        return sorted((ROOT / "campaigns").glob("*.yaml"))
    return [Path(n) if n.endswith(".yaml") else ROOT / "campaigns" / f"{n}.yaml" for n in names]


def servo_damping_per_s(c, ids) -> float:
    """The largest 2ζ_aω_a (1/s) over the campaign's sample ids ``ids`` (0 for the ideal
    actuator: no servo state)."""
    import numpy as np

    from marv_jax.engine.problem import Problem

    if c.actuator.ideal:
        return 0.0
    values = Problem(c).values(np.asarray(ids))
    n = len(ids)
    omega = values.get("actuator.omega_a", np.full(n, c.actuator.omega_a))
    zeta = values.get("actuator.zeta_a", np.full(n, c.actuator.zeta_a))
    return float(np.max(2.0 * np.asarray(zeta) * np.asarray(omega)))


def choose(path: Path, samples: int) -> dict:
    """One campaign's study: the converge result, reduced, with its choice."""
    from marv_jax.scenario import config
    from marv_jax.scenario.config.campaign import SamplerKind, grid_cells
    from marv_jax.studies import converge

    c = config.load_campaign(path)
    n = min(samples, c.samples)
    if c.sampler == SamplerKind.GRID:  # whole grids: a multiple of the cells
        cells = math.prod(grid_cells(c))
        n = min(c.samples, cells * max(1, round(samples / cells)))
    damping = servo_damping_per_s(c, range(n))
    dts = [d for d in converge.accepted_dts(path, CANDIDATES)
           if d == CANDIDATES[0] or d * damping <= SERVO_ACCURACY]
    t0 = time.perf_counter()
    res = converge.run_converge(path, dts, n)
    return {
        "campaign": str(path.relative_to(ROOT)), "samples": n, "dts": dts,
        "servo_damping_per_s": damping,
        "choice_dt": res["largest_passing_dt"], "wall_s": round(time.perf_counter() - t0, 1),
        "failed": res["failed"],
        "max_abs_diff": {d: {m: e["max_abs_diff"] for m, e in c["metrics"].items()}
                         for d, c in res["comparisons"].items()},
        "broken": {d: c["broken"] for d, c in res["comparisons"].items()},
        "status_changes": {d: c["status_changes"] for d, c in res["comparisons"].items()},
    }


def shipped_dt(path: Path) -> float:
    """The ``dt_s`` of a campaign file's ``sim:`` line."""
    m = _DT_LINE.search(path.read_text())
    if m is None:
        raise ValueError(f"{path}: no 'sim: {{..., dt_s: ...}}' line")
    return float(m.group(2))


def write_dt(path: Path, dt: float) -> None:
    """Set the ``dt_s`` of the campaign's ``sim:`` line to ``dt`` (s), in place."""
    text = path.read_text()
    new, n = _DT_LINE.subn(lambda m: f"{m.group(1)}{dt:g}", text, count=1)
    if n != 1:
        raise ValueError(f"{path}: no 'sim: {{..., dt_s: ...}}' line")
    path.write_text(new)


def markdown(entries: list[dict]) -> str:
    def fmt(v):
        return "—" if v is None else ("0" if v == 0 else f"{v:.2g}")

    lines = ["| campaign | samples | steps tried (s) | choice | failed at 0.5 ms | "
             "first broken at the next step | "
             + " | ".join(f"`{m}` at the choice" for m in _SHOWN) + " |",
             "|---|---|---|---|---|---|" + "---|" * len(_SHOWN)]
    for e in entries:
        choice = repr(e["choice_dt"])
        diffs = e["max_abs_diff"].get(choice, {})
        nxt = [d for d in e["dts"] if d > e["choice_dt"]]
        broken = ", ".join(e["broken"][repr(nxt[0])]) if nxt else "(none larger accepted)"
        lines.append(
            f"| {Path(e['campaign']).stem} | {e['samples']} | "
            f"{', '.join(f'{d:g}' for d in e['dts'])} | **{e['choice_dt']:g}** | "
            f"{e['failed'][repr(e['dts'][0])]} | {broken} | "
            + " | ".join(fmt(diffs.get(m)) for m in _SHOWN) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("campaigns", nargs="*", help="campaign stems or files (default: all)")
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--write", action="store_true", help="set each campaign's sim.dt_s")
    args = ap.parse_args(argv)
    old = json.loads(OUT.read_text()) if OUT.exists() else {}
    entries = []
    for path in campaigns(args.campaigns):
        try:
            e = choose(path, args.samples)
        except Exception as exc:  # noqa: BLE001 — recorded, the others still run
            print(f"{path.name}: not studied: {type(exc).__name__}: {exc}", flush=True)
            continue
        entries.append(e)
        old[e["campaign"]] = e
        OUT.write_text(json.dumps(old, indent=1, sort_keys=True) + "\n")
        print(f"{e['campaign']}: {e['choice_dt']:g} s ({e['wall_s']:.0f} s)", flush=True)
        if args.write and shipped_dt(path) != e["choice_dt"]:
            write_dt(path, e["choice_dt"])
    print(markdown(entries))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
