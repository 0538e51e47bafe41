"""Run every benchmark in bench/ and write bench/results.md (figures, ratios, the machine).

    .venv/bin/python bench/run_all.py            # all benchmarks
    .venv/bin/python bench/run_all.py synth      # only bench_synth.py

Each ``bench_*.py`` prints its own figures (and ratios against a baseline measured in the same
run); this collects their output verbatim under a header describing the machine.
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

# Arguments per benchmark: on the default run's data when it exists (`dvc repro` first), and the
# 2-workers-vs-1 comparison of the parallel frame loops.
ARGS: dict[str, list[str]] = {
    "bench_recon": ["--raw", "data/raw/00", "--frames", "20", "--workers", "2"],
    "bench_render": ["--fused", "data/fused/00", "--raw", "data/raw/00", "--frames", "10", "--workers", "2"],
    "bench_train": ["--features-dir", "data/features", "--gt-dir", "data/gt"],
}
NEEDS = {"bench_recon": "data/raw/00", "bench_render": "data/fused/00", "bench_train": "data/gt/00.zarr"}


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 2**20:.0f} GiB RAM"
    except (OSError, ValueError, IndexError):
        pass
    gpu = "no GPU"
    try:
        import torch

        if torch.cuda.is_available():
            gpu = torch.cuda.get_device_name(0)
    except ImportError:
        pass
    return f"{cpu}, {os.cpu_count()} cores{mem}, {gpu}; {platform.platform()}; Python {platform.python_version()}"


def main(argv: list[str]) -> int:
    only = set(argv)
    scripts = sorted(p for p in HERE.glob("bench_*.py")
                     if not only or p.stem.removeprefix("bench_") in only)
    lines = ["# Benchmark results", "",
             f"Run {dt.datetime.now(dt.timezone.utc):%Y-%m-%d %H:%M} UTC on: {machine()}", "",
             "Command: `.venv/bin/python bench/run_all.py`. Every ratio compares against a",
             "baseline measured in the same run.", ""]
    failed = 0
    targets: list[str] = []
    for script in scripts:
        print(f"== {script.name}", flush=True)
        t0 = time.perf_counter()
        args = ARGS.get(script.stem, [])
        if script.stem in NEEDS and not (HERE.parent / NEEDS[script.stem]).exists():
            args = []  # no pipeline data yet: the benchmark's own synthetic inputs
        res = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True,
                             cwd=HERE.parent)
        took = time.perf_counter() - t0
        print(res.stdout, end="")
        targets += [ln for ln in res.stdout.splitlines() if ln.startswith("TARGET |")]
        status = "ok" if res.returncode == 0 else f"FAILED (exit {res.returncode})"
        failed += res.returncode != 0
        lines += [f"## {script.stem} ({status}, {took:.0f} s)", "",
                  f"`python bench/{script.name} {' '.join(args)}`", "", "```", res.stdout.rstrip()]
        if res.returncode:
            lines.append(res.stderr.rstrip()[-3000:])
        lines += ["```", ""]
    if targets:  # the summary goes first, under the header
        table = ["## Targets", "", "| target | measured | aim | |", "| --- | --- | --- | --- |"]
        table += ["| " + " | ".join(c.strip() for c in ln.split("|")[1:]) + " |" for ln in targets]
        lines[7:7] = table + [""]
    (HERE / "results.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {HERE / 'results.md'}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
