"""Every relative link in the README, the CHANGELOG and docs/ points at a file that exists, and
every ``#anchor`` at a heading of that file (GitHub's slugs), so a renamed section cannot leave
a dead link behind."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped (word characters, spaces
    and hyphens kept), spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    out: set[str] = set()
    fence = False
    for line in page.read_text(encoding="utf-8").splitlines():
        if line.startswith("```"):
            fence = not fence
        m = None if fence else re.match(r"^#{1,6}\s+(.*)", line)
        if m:
            s = slug(m.group(1))
            n, base = 1, s
            while s in out:   # GitHub numbers repeated headings
                s, n = f"{base}-{n}", n + 1
            out.add(s)
    return out


def test_slug_of_a_heading_with_code_and_punctuation() -> None:
    assert slug("Averaged in the train stage (`train.members=3`, 2026-12-24, later)") == \
        "averaged-in-the-train-stage-trainmembers3-2026-12-24-later"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_and_anchors_resolve(page: Path) -> None:
    bad = []
    for target in LINK.findall(page.read_text(encoding="utf-8")):
        if re.match(r"^[a-z]+:", target):   # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            bad.append(f"{target}: no file {dest}")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            bad.append(f"{target}: no heading '{anchor}' in {dest.relative_to(ROOT)}")
    assert not bad, "\n".join(bad)
