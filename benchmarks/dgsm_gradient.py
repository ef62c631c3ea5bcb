"""Issue 16: what the DGSM study's reverse-mode gradient costs, and three leads to cut it.

    python -m benchmarks.dgsm_gradient VARIANT [DURATION_S]

VARIANT: ``base`` (the study as ``marv dgsm`` runs it: ``worst_case.Search``'s jitted, vmapped
``value_and_grad`` of the smooth surrogate through the remat'ed RK4 scan, 64 points on one
device), ``shard`` (the 64 points sharded over the two CPU devices), ``unroll`` (the RK4 stages
unrolled, ``stage_unroll=4``, inside the gradient's scan), ``forward`` (one JVP per box
coordinate, vmapped: ``Search(mode="forward")``), ``central`` (central differences in u: the
surrogate's forward pass at 2k + 1 points a point, one batched call: ``Search(mode="central")``).
The main job's plant (``campaigns/paper_dispersion.yaml``, its flight computer continuous:
the search's smooth surrogate has no sampled law) shortened to DURATION_S (default 2 s: the
cost of a step does not depend on the values, and in 2 s the roll command has not fired, so
the gradients are 0 — a measurement of cost, not of sensitivities). Prints the first call
(trace, compile, run) and a second call, wall and process CPU seconds. Each run uses a cache
folder of its own under /tmp, emptied first, so the first call compiles. Results:
benchmarks/RESULTS.md.
"""

from __future__ import annotations

import functools
import os
import resource
import shutil
import sys
import time
from pathlib import Path

VARIANTS = ("base", "shard", "unroll", "forward", "central")
POINTS = 64  # marv dgsm's default and the main job's --points


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    variant = argv[0] if argv else "base"
    duration = argv[1] if len(argv) > 1 else "2"
    if variant not in VARIANTS:
        print(f"variant: one of {', '.join(VARIANTS)}", file=sys.stderr)
        return 2
    flags = os.environ.get("XLA_FLAGS", "")
    os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count=2".strip()
    folder = Path(f"/tmp/marv_dgsm_gradient_{variant}")
    shutil.rmtree(folder, ignore_errors=True)
    os.environ["MARV_CACHE_DIR"] = str(folder)

    import jax
    import jax.numpy as jnp
    import numpy as np

    import marv_jax  # noqa: F401  (float64)
    from marv_jax.numerics import integrate
    from marv_jax.scenario import config
    from marv_jax.studies import dgsm, worst_case

    if variant == "unroll":
        worst_case.integrate = functools.partial(integrate.integrate, stage_unroll=4)
    root = Path(__file__).resolve().parent.parent
    c = config.load_campaign(root / "campaigns" / "paper_dispersion.yaml",
                             [f"sim.duration_s={duration}", "controller.rate_hz=0",
                              "controller.delay_s=0"])
    mode = variant if variant in ("forward", "central") else "reverse"
    search = worst_case.Search(c, mode=mode)
    u = dgsm.dgsm_points(search.box, POINTS, 1)
    held = dgsm._held_values(search, POINTS)
    x = jnp.asarray(search.box.values(u, held))
    jac = jnp.asarray(search.box.jacobian(u))
    if variant == "shard":
        from jax.sharding import NamedSharding, PartitionSpec

        mesh = jax.sharding.Mesh(np.array(jax.devices()[:2]), ("points",))
        sharding = NamedSharding(mesh, PartitionSpec("points"))
        x, jac = jax.device_put(x, sharding), jax.device_put(jac, sharding)
    nominal = jax.tree_util.tree_leaves(search.smooth_nominal)
    call = jax.jit(search.batched)  # shard: one device's program, its points sharded by jit
    times = []
    for _ in range(2):
        c0, t0 = _cpu_s(), time.perf_counter()
        if variant == "shard":
            jax.block_until_ready(call(x, jac, search.smooth_nominal))
        else:
            compiled, _ = search.program(POINTS)
            jax.block_until_ready(compiled(x, jac, *nominal))
        times.append((time.perf_counter() - t0, _cpu_s() - c0))
    (w1, c1), (w2, c2) = times
    out = (call(x, jac, search.smooth_nominal) if variant == "shard"
           else search.program(POINTS)[0](x, jac, *nominal))
    np.save(folder.parent / f"marv_dgsm_gradient_{variant}.npy", np.asarray(out[1]))
    print(f"{variant}, {duration} s, {POINTS} points, {jac.shape[1]} coordinates: first call "
          f"{w1:.1f} s wall ({c1:.1f} CPU-s), second {w2:.1f} s wall ({c2:.1f} CPU-s); "
          f"load {os.getloadavg()[0]:.2f}")
    shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
