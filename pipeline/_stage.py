"""Shared plumbing for stage entry points: paths from the command line, settings from params.

Every stage is ``python -m pipeline.<stage> [--params params.yaml] PATHS... [key=value ...]``:
positional paths come from ``dvc.yaml``; trailing ``key=value`` items are Hydra-style overrides
(for tests and one-off runs; DVC runs use ``params.yaml`` as it is).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

from meshedup.config import ConfigError, Params, load_params

log = logging.getLogger("meshedup")


def run_stage(name: str, add_paths: Callable[[argparse.ArgumentParser], None],
              main: Callable[[argparse.Namespace, Params], str],
              argv: Sequence[str] | None = None) -> None:
    """Parse ``argv``, load params, call ``main(args, params)``; print its one-line summary.

    Errors the user can fix (bad params, bad input files) exit with status 2 and one clear line;
    Ctrl-C exits with 130 (the shell's convention) and one line, not a traceback.
    """
    ap = argparse.ArgumentParser(prog=f"python -m pipeline.{name}")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"), help="params file")
    add_paths(ap)
    ap.add_argument("overrides", nargs="*", help="Hydra-style overrides, e.g. train.epochs=1")
    args = ap.parse_intermixed_args(argv)  # options (e.g. --truth) may precede key=value overrides
    logging.basicConfig(level=logging.INFO, format=f"[{name}] %(message)s", stream=sys.stderr)
    t0 = time.perf_counter()
    try:
        params = load_params(args.params, args.overrides)
        summary = main(args, params)
    except (ConfigError, ValueError, FileNotFoundError, RuntimeError) as exc:
        log.error("%s: %s", type(exc).__name__, exc)
        raise SystemExit(2) from exc
    except KeyboardInterrupt:
        log.error("interrupted: nothing published (outputs appear only when a stage completes)")
        raise SystemExit(130) from None
    log.info("%s (%.1f s)", summary, time.perf_counter() - t0)
