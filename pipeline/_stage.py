"""Shared plumbing for stage entry points: paths from the command line, settings from params.

Every stage is ``python -m pipeline.<stage> [--params params.yaml] PATHS... [key=value ...]``:
positional paths come from ``dvc.yaml``; trailing ``key=value`` items are Hydra-style overrides
(for tests and one-off runs; DVC runs use ``params.yaml`` as it is).

Exit statuses: 0 done; 2 bad input (:class:`meshedup.core.errors.InputError`, or a missing input file),
one line naming the file or key; 3 this machine lacks something
(:class:`meshedup.core.errors.EnvironmentUnavailable`, e.g. no headless OpenGL), one line saying
what to do; 130 Ctrl-C, one line; anything else is a bug: Python's traceback and status 1.
``MESHEDUP_TRACEBACK=1`` in the environment adds the traceback to the one-line errors too.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path
from typing import Callable, NoReturn, Sequence

from meshedup.core.config import Params, load_params
from meshedup.core.errors import EnvironmentUnavailable, InputError

log = logging.getLogger("meshedup")

EXIT_INPUT = 2
"""Bad input: params, a file or store (InputError), or a missing input file (FileNotFoundError)."""
EXIT_ENVIRONMENT = 3
"""Something this machine lacks (EnvironmentUnavailable)."""
EXIT_INTERRUPTED = 130
"""Ctrl-C (the shell's convention for SIGINT)."""
TRACEBACK_ENV = "MESHEDUP_TRACEBACK"
"""Set to 1 to print the traceback of input and environment errors too."""


def _fail(exc: BaseException, status: int) -> NoReturn:
    """Report ``exc`` in one line (with its traceback if ``MESHEDUP_TRACEBACK`` is set), exit."""
    show = os.environ.get(TRACEBACK_ENV, "").strip().lower() not in ("", "0", "false", "no")
    log.error("%s: %s", type(exc).__name__, exc, exc_info=exc if show else None)
    raise SystemExit(status) from exc


def run_stage(name: str, add_paths: Callable[[argparse.ArgumentParser], None],
              main: Callable[[argparse.Namespace, Params], str],
              argv: Sequence[str] | None = None) -> None:
    """Parse ``argv``, load params, call ``main(args, params)``; print its one-line summary.

    Errors the user can fix print one clear line: bad params or input files exit with status 2,
    a missing library or platform with 3; Ctrl-C exits with 130. Any other exception is a bug and
    propagates (traceback, status 1). See the module docstring.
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
    except (InputError, FileNotFoundError) as exc:
        _fail(exc, EXIT_INPUT)
    except EnvironmentUnavailable as exc:
        _fail(exc, EXIT_ENVIRONMENT)
    except KeyboardInterrupt:
        log.error("interrupted: nothing published (outputs appear only when a stage completes)")
        raise SystemExit(EXIT_INTERRUPTED) from None
    log.info("%s (%.1f s)", summary, time.perf_counter() - t0)
