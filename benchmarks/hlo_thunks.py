"""What a compiled program runs per step: the thunks (fusions, copies) of its loops' bodies,
counted in XLA's optimised HLO text and attributed to the innermost function of ours on their
stack frame.

On XLA:CPU the sweep's time per step is close to proportional to the thunks it dispatches
(each one pass over the chunk; benchmarks/RESULTS.md, "Where the engine's time goes"), so two
trees' counts on the same campaign say where one pays for work the other does not, without a
quiet machine. Timings still decide; this says where to look.

Getting the text: run the campaign with a fresh cache folder (so that it compiles) and XLA's
dump, e.g.

    MARV_CACHE_DIR=$(mktemp -d) XLA_FLAGS=--xla_dump_to=DUMP \\
        python -m marv_jax.cli run CAMPAIGN.yaml --out OUT --devices 1

then pass the largest ``*jit_kernel*``/``*jit_call*cpu_after_optimizations.txt`` of each tree:

    python -m benchmarks.hlo_thunks OLD.txt NEW.txt
"""

from __future__ import annotations

import argparse
import collections
import re
from pathlib import Path

_OURS = ("marv_jax/",)
_PLUMBING = ("numerics/trig.py", "numerics/integrate.py", "numerics/tree.py", "trig.py",
             "integrate.py", "tree.py")  # ours, but not where a model's work is written


def _computations(text: str) -> dict[str, str]:
    out = {}
    for comp in re.split(r"\n(?=\S)", text):
        m = re.match(r"(?:ENTRY )?%?([\w.\-]+)\s", comp.split("\n", 1)[0])
        if m:
            out[m[1]] = comp
    return out


def loop_bodies(text: str) -> list[dict]:
    """Each ``while`` of the module: its body's name and its fusions, copies and instructions
    (one entry per while, outermost first as they appear)."""
    comps = _computations(text)
    out = []
    for comp in comps.values():
        for w in re.finditer(r"while\(.*?body=%?([\w.\-]+)", comp):
            body = comps.get(w[1], "")
            out.append({"body": w[1], "fusions": len(re.findall(r" fusion\(", body)),
                        "copies": len(re.findall(r" copy\(", body)),
                        "instructions": len(re.findall(r"^\s+%\S+ = ", body, re.M))})
    return out


def _frames(text: str):
    tables = {"FileNames": {}, "FunctionNames": {}, "FileLocations": {}, "StackFrames": {}}
    section = None
    for line in text.split("\n"):
        s = line.strip()
        if s in tables:
            section = s
            continue
        if section is None or not re.match(r"^\d+ ", s):
            continue
        i, rest = s.split(" ", 1)
        if section in ("FileNames", "FunctionNames"):
            tables[section][int(i)] = rest.strip('"')
        elif section == "FileLocations":
            m = re.search(r"file_name_id=(\d+) function_name_id=(\d+)", rest)
            tables[section][int(i)] = (int(m[1]), int(m[2]))
        else:
            m = re.search(r"file_location_id=(\d+) parent_frame_id=(\d+)", rest)
            tables[section][int(i)] = (int(m[1]), int(m[2]))
    return tables


def _function(frame: int, t) -> str:
    """The innermost function of ours (not numerics' plumbing) on the stack ``frame``."""
    seen = set()
    while frame in t["StackFrames"] and frame not in seen:
        seen.add(frame)
        loc, parent = t["StackFrames"][frame]
        f, fn = t["FileLocations"][loc]
        path = t["FileNames"][f]
        if any(o in path for o in _OURS) and not path.endswith(_PLUMBING):
            return t["FunctionNames"][fn]
        frame = parent
    return "?"


def attribute(text: str) -> collections.Counter:
    """Thunks inside the loops' bodies, by (kind, function): kind 'fusion' or 'copy'."""
    t = _frames(text)
    comps = _computations(text)
    bodies = {b["body"] for b in loop_bodies(text)}
    out = collections.Counter()
    for name in bodies:
        for line in comps.get(name, "").split("\n")[1:]:
            m = re.search(r"= \S+ (fusion|copy)\(", line)
            if not m:
                continue
            sf = re.search(r"stack_frame_id=(\d+)", line)
            out[(m[1], _function(int(sf[1]), t) if sf else "?")] += 1
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("old", type=Path)
    ap.add_argument("new", type=Path)
    a = ap.parse_args(argv)
    old, new = a.old.read_text(), a.new.read_text()
    for label, text in (("old", old), ("new", new)):
        for b in loop_bodies(text):
            print(f"{label}: loop {b['body'][:40]}: {b['fusions']} fusions, {b['copies']} copies,"
                  f" {b['instructions']} instructions")
    x, y = attribute(old), attribute(new)
    print(f"in the loops: old {sum(x.values())} thunks, new {sum(y.values())}")
    for k in sorted(set(x) | set(y), key=lambda k: (-(y[k] - x[k]), k)):
        if x[k] != y[k]:
            print(f"{y[k] - x[k]:+4d}  old {x[k]:4d}  new {y[k]:4d}  {k[0]:6s} {k[1]}")


if __name__ == "__main__":
    main()
