"""The README's results table is the report's Table I (meshedup.report.readme)."""

from __future__ import annotations

from pathlib import Path

import pytest

from meshedup.report.readme import BEGIN, END, ReadmeError, main, table_one, with_results

ROOT = Path(__file__).resolve().parents[1]
REPORT = """# Meshed Up — evaluation report

intro

## Table I — depth error correction (mean of folds, scale 0.25)

prose

| Model | RMSE |
| --- | --- |
| baseline | 0.0593 |

### The correction bar

| Fold | x |
"""


def test_table_one_takes_the_heading_and_the_first_table_only():
    block = table_one(REPORT)
    assert block.splitlines()[0].startswith("**Table I — depth error correction")
    assert "| baseline | 0.0593 |" in block and "Fold" not in block and "prose" not in block


def test_the_block_between_the_markers_is_replaced(tmp_path):
    readme = f"# x\n\n{BEGIN}\nold\n{END}\n\nafter\n"
    out = with_results(readme, "new")
    assert out == f"# x\n\n{BEGIN}\nnew\n{END}\n\nafter\n"
    with pytest.raises(ReadmeError, match="needs one"):
        with_results("# no markers\n", "new")
    with pytest.raises(ReadmeError, match="no '## Table I'"):
        table_one("# empty report\n")
    r, p = tmp_path / "README.md", tmp_path / "report.md"
    r.write_text(readme)
    p.write_text(REPORT)
    assert main(["--readme", str(r), "--report", str(p), "--check"]) == 1
    assert main(["--readme", str(r), "--report", str(p)]) == 0
    assert main(["--readme", str(r), "--report", str(p), "--check"]) == 0
    assert "| baseline | 0.0593 |" in r.read_text()


def test_the_repository_readme_shows_the_committed_report(tmp_path):
    """Against the report as committed (a local ``dvc repro`` may rewrite the working copy)."""
    import subprocess

    res = subprocess.run(["git", "show", "HEAD:data/report/report.md"], cwd=ROOT, capture_output=True,
                         text=True)
    if res.returncode:
        pytest.skip("no committed data/report/report.md (not a git checkout of the project)")
    (tmp_path / "report.md").write_text(res.stdout)
    assert main(["--readme", str(ROOT / "README.md"), "--report", str(tmp_path / "report.md"),
                 "--check"]) == 0
