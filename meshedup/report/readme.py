"""The README's results table, copied from the report the run wrote (never typed by hand).

``python -m meshedup.report.readme`` replaces the block between ``<!-- results:begin -->`` and
``<!-- results:end -->`` in ``README.md`` with Table I of ``data/report/report.md`` (git-tracked,
written by the report stage); ``--check`` only says whether the README is current (exit 1 if
not). tests/test_readme_results.py runs the check on the repository.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from meshedup.core.errors import InputError

BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
TABLE_HEADING = "## Table I"


class ReadmeError(InputError):
    """A README without the markers, or a report without Table I."""


def table_one(report_md: str) -> str:
    """Table I of a report: its heading line, then the table (the first run of ``|`` lines)."""
    lines = report_md.splitlines()
    try:
        start = next(i for i, ln in enumerate(lines) if ln.startswith(TABLE_HEADING))
    except StopIteration:
        raise ReadmeError(f"the report has no '{TABLE_HEADING}' section") from None
    rows: list[str] = []
    for ln in lines[start + 1:]:
        if ln.startswith("|"):
            rows.append(ln)
        elif rows:
            break
    if not rows:
        raise ReadmeError(f"the report's '{TABLE_HEADING}' section has no table")
    heading = lines[start].lstrip("#").strip()
    return "\n".join([f"**{heading}** (from `data/report/report.md`)", "", *rows])


def with_results(readme: str, block: str) -> str:
    """``readme`` with the text between the markers replaced by ``block``."""
    if readme.count(BEGIN) != 1 or readme.count(END) != 1 or readme.index(BEGIN) > readme.index(END):
        raise ReadmeError(f"the README needs one '{BEGIN}' before one '{END}'")
    head, rest = readme.split(BEGIN)
    _, tail = rest.split(END)
    return f"{head}{BEGIN}\n{block}\n{END}{tail}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--readme", type=Path, default=Path("README.md"))
    ap.add_argument("--report", type=Path, default=Path("data/report/report.md"))
    ap.add_argument("--check", action="store_true", help="exit 1 if the README is not current")
    a = ap.parse_args(argv)
    for p in (a.readme, a.report):
        if not p.is_file():
            print(f"{p}: not found", file=sys.stderr)
            return 2
    try:
        new = with_results(a.readme.read_text(), table_one(a.report.read_text()))
    except ReadmeError as exc:
        print(f"{a.readme} / {a.report}: {exc}", file=sys.stderr)
        return 2
    if new == a.readme.read_text():
        return 0
    if a.check:
        print(f"{a.readme}: results table differs from {a.report} (run python -m meshedup.report.readme)",
              file=sys.stderr)
        return 1
    a.readme.write_text(new)
    print(f"{a.readme}: results table updated from {a.report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
