"""Stage command lines: options may come before or after the trailing key=value overrides."""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline._stage import run_stage


def test_option_before_overrides_is_parsed(capsys) -> None:
    seen = {}

    def paths(ap: argparse.ArgumentParser) -> None:
        ap.add_argument("src", type=Path)
        ap.add_argument("--truth", type=Path, default=None)

    def main(args: argparse.Namespace, params) -> str:
        seen.update(src=args.src, truth=args.truth, epochs=params.train.epochs)
        return "ok"

    # the evaluate stage's shape: positional paths, then --truth DIR, then overrides
    run_stage("t", paths, main, ["data/x", "--truth", "data/truth", "train.epochs=3"])
    assert seen == {"src": Path("data/x"), "truth": Path("data/truth"), "epochs": 3}
    run_stage("t", paths, main, ["data/x", "train.epochs=4", "--truth", "data/t2"])
    assert seen == {"src": Path("data/x"), "truth": Path("data/t2"), "epochs": 4}
