"""Benchmark: DVC's own bookkeeping per stage (the time a `dvc repro` spends outside the stages).

    .venv/bin/python bench/bench_dvc.py [--lock dvc.lock] [--params params.yaml] [--reps 3]

After every stage it runs, DVC reads the whole dvc.lock with ruamel.yaml's round-trip loader (pure
Python, keeps comments and order), puts the stage's entry in and writes the file back; before a
stage it reads params.yaml (and dvc.yaml) with the safe loader, which is libyaml in C when
ruamel.yaml.clib is installed and pure Python otherwise. Prints:

1. the lock round trip (read + write) on the repository's dvc.lock, and on that lock doubled (a
   second set of sequences' entries beside the default's, as after the real leave-one-out), in s
   and ms per 1,000 lines;
2. the safe load of params.yaml and dvc.yaml, pure Python beside the C loader, and the ratio;
3. what the round trips add up to over a run: each of ``--stages`` stages rewrites a lock growing
   from ``--start-lines`` by the measured lines per stage (the real leave-one-out by default:
   52 stages after the default's 41).
"""

from __future__ import annotations

import argparse
import io
import time
from pathlib import Path
from typing import Callable

from dvc.utils.serialize._yaml import _dump, parse_yaml_for_update
from ruamel.yaml import YAML


def best_of(fn: Callable[[], object], reps: int) -> float:
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def round_trip(text: str) -> None:
    data = parse_yaml_for_update(text, "dvc.lock")
    _dump(data, io.StringIO())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lock", type=Path, default=Path("dvc.lock"))
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--dvc-yaml", type=Path, default=Path("dvc.yaml"))
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--stages", type=int, default=52, help="stages in the modelled run")
    ap.add_argument("--start-lines", type=int, default=None,
                    help="lock lines when the modelled run starts (default: the lock's own)")
    args = ap.parse_args()
    for p in (args.lock, args.params, args.dvc_yaml):
        if not p.is_file():
            raise SystemExit(f"bench_dvc: {p}: no such file (run from the repository root)")

    lock = args.lock.read_text()
    stages = len(YAML(typ="safe").load(lock).get("stages", {}))
    doubled = lock + "".join(  # the same entries again under other stage names
        "  x_" + line[2:] if line.startswith("  ") and not line.startswith("   ") else line
        for line in lock.splitlines(keepends=True)[2:])  # past "schema:" and "stages:"
    n1, n2 = lock.count("\n"), doubled.count("\n")
    t1, t2 = best_of(lambda: round_trip(lock), args.reps), best_of(lambda: round_trip(doubled), args.reps)
    print(f"1. dvc.lock round trip (ruamel round-trip load + dump, what DVC does after each stage), best of {args.reps}:")
    print(f"   {args.lock}: {n1} lines, {stages} stages: {t1:.2f} s ({1e6 * t1 / n1:.0f} ms per 1,000 lines)")
    print(f"   doubled: {n2} lines: {t2:.2f} s ({1e6 * t2 / n2:.0f} ms per 1,000 lines; {t2 / t1:.2f}x)")

    print("2. safe load (what DVC uses for params.yaml and dvc.yaml), best of", args.reps)
    pure = YAML(typ="safe", pure=True)
    fast = YAML(typ="safe")
    c_loader = fast.Parser is not None and fast.Parser.__name__ == "CParser"
    for p in (args.params, args.dvc_yaml):
        text = p.read_text()
        assert pure.load(text) == fast.load(text), f"{p}: the C and pure loaders disagree"
        tp, tf = best_of(lambda: pure.load(text), args.reps), best_of(lambda: fast.load(text), args.reps)
        print(f"   {p} ({text.count(chr(10))} lines): pure Python {1e3 * tp:.1f} ms, "
              f"{'C (ruamel.yaml.clib)' if c_loader else 'C loader NOT installed, pure again'} "
              f"{1e3 * tf:.1f} ms, ratio {tp / tf:.1f}x")

    per_line = t2 / n2
    per_stage = (n1 / stages) if stages else 0.0
    start = args.start_lines if args.start_lines is not None else n1
    total = sum(per_line * (start + per_stage * (i + 1)) for i in range(args.stages))
    print(f"3. modelled run: {args.stages} stages, lock from {start} lines (+{per_stage:.0f} per stage): "
          f"{total / 60:.1f} min of lock round trips "
          f"({total / args.stages:.1f} s per stage; from an empty lock: "
          f"{sum(per_line * per_stage * (i + 1) for i in range(args.stages)) / 60:.1f} min)")


if __name__ == "__main__":
    main()
