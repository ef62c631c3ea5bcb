"""Where the engine's sweep spends its CPU time: ``perf record`` on the campaign kernel.

``python -m benchmarks.profile`` starts a worker that compiles ``marv run``'s kernel for the
benchmark scenario (chunk 1024 on every core's XLA device, 100-step window), warms it up, then
attaches ``perf record`` to itself for the timed sweep only (no tracing or compilation in the
profile). The samples are grouped by shared object — XLA's JIT-compiled fusions ``[JIT]``, libm
(scalar transcendental calls), the XLA runtime (``libjax_common``: thunk executor, thread pool),
libc, Python — and written to ``benchmarks/profile.json``, which ``benchmarks.report`` renders
in RESULTS.md. Needs Linux ``perf`` (``perf_event_paranoid`` ≤ 1 or root); without it the script
says so and writes nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUT = HERE / "profile.json"
_GROUPS = (("[JIT]", "XLA JIT code (the fusions)"), ("libm", "libm (scalar sin, cos, atan2, log)"),
           ("libjax_common", "XLA runtime (thunk executor, thread pool)"), ("libc", "libc"),
           ("python", "Python"), ("kernel", "kernel"))


def _group(dso: str) -> str:
    for key, label in _GROUPS:
        if key in dso:
            return label
    return "other"


def worker(n: int, data: str) -> None:
    import jax

    from benchmarks import scenario

    pl = scenario.plant(steps=100, chunk_size=1024)
    kern = scenario.sweep_kernel(pl, 1024)
    scenario.sweep(pl, kern, 2048, 1024)  # warm-up
    perf = subprocess.Popen(["perf", "record", "-F", "999", "-o", data, "-p", str(os.getpid())],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(1.0)
    t0 = time.perf_counter()
    scenario.sweep(pl, kern, n, 1024)
    wall = time.perf_counter() - t0
    perf.send_signal(signal.SIGINT)
    perf.wait()
    print(json.dumps({"devices": len(jax.devices()), "samples": n, "steps": 100,
                      "sample_steps_per_s": n * 100 / wall}))


def summarise(data: str) -> dict:
    rep = subprocess.run(["perf", "report", "-i", data, "--stdio", "--no-children", "-g", "none",
                          "--sort", "dso,sym"], capture_output=True, text=True, check=True).stdout
    groups: dict[str, float] = {}
    symbols = []
    for line in rep.splitlines():
        m = re.match(r"\s*([\d.]+)%\s+(\S+(?: tid \d+)?)\s+\[(.)\]\s+(.*)$", line)
        if not m:
            continue
        pct, dso, sym = float(m.group(1)), m.group(2), m.group(4).strip()
        groups[_group(dso)] = groups.get(_group(dso), 0.0) + pct
        if not dso.startswith("[JIT]"):
            symbols.append({"percent": pct, "dso": dso, "symbol": sym[:90]})
    total = sum(groups.values()) or 1.0  # perf rounds each line: renormalise to 100 %
    groups = {k: round(100.0 * v / total, 1) for k, v in groups.items()}
    return {"groups": dict(sorted(groups.items(), key=lambda kv: -kv[1])),
            "top_symbols": symbols[:10]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.profile", description=__doc__)
    ap.add_argument("--samples", type=int, default=40_960)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        worker(a.samples, a.worker)
        return 0
    if shutil.which("perf") is None:
        print("perf is not installed: no profile")
        return 0
    cores = os.cpu_count() or 1
    env = dict(os.environ)
    env.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={cores}")
    with tempfile.TemporaryDirectory() as tmp:
        data = str(Path(tmp) / "perf.data")
        r = subprocess.run([sys.executable, "-m", "benchmarks.profile", "--worker", data,
                            "--samples", str(a.samples)], env=env, capture_output=True,
                           text=True, cwd=HERE.parent)
        if r.returncode != 0 or not Path(data).exists():
            print("perf record failed (perf_event_paranoid?):", r.stderr[-2000:])
            return 0
        run = json.loads(r.stdout.strip().splitlines()[-1])
        res = {"date": time.strftime("%Y-%m-%dT%H:%M:%S"), "run": run, **summarise(data)}
    if OUT.exists() and "before" in json.loads(OUT.read_text()):
        res["before"] = json.loads(OUT.read_text())["before"]  # a recorded earlier profile
    OUT.write_text(json.dumps(res, indent=1) + "\n")
    for label, pct in res["groups"].items():
        print(f"{pct:6.2f} %  {label}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
