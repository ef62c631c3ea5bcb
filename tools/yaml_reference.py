"""Rewrite the generated key reference of docs/yaml.md from the schema (issue 28 item 9).

    python tools/yaml_reference.py          # rewrite the tables between the markers
    python tools/yaml_reference.py --check  # exit 1 (and say so) when docs/yaml.md is stale

The scenario's and the campaign's tables come from ``marv_jax.scenario.docs``; the bounds
file's from the bound models of ``marv_jax.analysis.check`` (a floor above the schema, hence
this script outside the package). The prose around the markers is hand-written and kept.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from marv_jax.analysis import check
from marv_jax.scenario import docs

DOC = Path(__file__).resolve().parents[1] / "docs" / "yaml.md"


def bounds_table() -> str:
    """The keys of a bounds file (``check.BoundsFile``): one list ``bounds`` of bounds."""
    members = docs.union_members(check.BoundsFile.model_fields["bounds"].annotation)
    rows = [("bounds", "**required**", "list of bounds", "",
             "the envelope `marv check` gates on (keys below, `bounds[].…`)")]
    rows += docs.union_rows(members, "statistic", "bounds[].")
    return docs.table(rows)


def render(text: str) -> str:
    """docs/yaml.md's text with every generated table current."""
    text = docs.replace_between(text, "SCENARIO-KEYS", docs.scenario_reference())
    text = docs.replace_between(text, "CAMPAIGN-KEYS", docs.campaign_table())
    return docs.replace_between(text, "BOUNDS-KEYS", bounds_table())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="exit 1 when docs/yaml.md is not current (write nothing)")
    args = parser.parse_args(argv)
    text = DOC.read_text(encoding="utf-8")
    new = render(text)
    if args.check:
        if new != text:
            print(f"{DOC} is not current: run python tools/yaml_reference.py", file=sys.stderr)
            return 1
        return 0
    if new != text:
        DOC.write_text(new, encoding="utf-8")
        print(f"rewrote {DOC}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
