"""Write an aerodynamic table (docs/model.md §4a) sampled from an analytic model.

    python tools/aero_table.py OUT.csv                        # the default vehicle's model
    python tools/aero_table.py OUT.parquet --scenario campaigns/paper_nominal.yaml
    python tools/aero_table.py OUT.csv --mach 1 40 --alpha 30 1 --beta 30 1

The table holds the analytic coefficients of the scenario's ``aero`` section (default: the
default vehicle's) on the grid mach × alpha_deg × beta_deg: ``--mach`` lists the Mach points
(the analytic model does not depend on Mach: two points span the flight and the rest is
clamped), ``--alpha LIMIT STEP`` and ``--beta LIMIT STEP`` space −LIMIT … LIMIT degrees by STEP.
A table of the default model flies the default flights within its interpolation error
(tests/model/test_aero_table.py): only c_x (quadratic in α and β) is not reproduced exactly,
by at most (c_x^α h_α² + c_x^β² h_β²)/4 for steps h.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def write_analytic_table(out, aero=None, mach=(1.0, 40.0), alpha_deg=(30.0, 1.0),
                         beta_deg=(30.0, 1.0)) -> Path:
    """Write the table of the analytic ``aero`` (``types.Aero``; default: the default model)
    on the grid ``mach`` × ±``alpha_deg[0]`` by ``alpha_deg[1]`` × ±``beta_deg[0]`` by
    ``beta_deg[1]`` degrees to ``out`` (CSV or Parquet); returns its path."""
    from marv_jax.model import aero_table
    from marv_jax.model.types import Aero
    from marv_jax.scenario import config

    def axis(limit, step):
        n = int(round(2 * limit / step))
        return np.linspace(-limit, limit, n + 1)

    al, be = axis(*alpha_deg), axis(*beta_deg)
    cols = aero_table.sample_analytic(aero if aero is not None else Aero(), np.asarray(mach),
                                      np.deg2rad(al), np.deg2rad(be))
    return config.write_table(out, mach, al, be, cols)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", help="the table file to write (.csv or .parquet)")
    parser.add_argument("--scenario", help="take the analytic coefficients from this YAML")
    parser.add_argument("--mach", type=float, nargs="+", default=[1.0, 40.0])
    parser.add_argument("--alpha", type=float, nargs=2, default=[30.0, 1.0],
                        metavar=("LIMIT_DEG", "STEP_DEG"))
    parser.add_argument("--beta", type=float, nargs=2, default=[30.0, 1.0],
                        metavar=("LIMIT_DEG", "STEP_DEG"))
    args = parser.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", True)
    aero = None
    if args.scenario:
        from marv_jax.scenario import config

        sc = (config.load_campaign(args.scenario) if config.is_campaign_file(args.scenario)
              else config.load_scenario(args.scenario))
        aero = config.to_params(sc).aero
    path = write_analytic_table(args.out, aero, args.mach, args.alpha, args.beta)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
