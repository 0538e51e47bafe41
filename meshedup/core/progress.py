"""Progress bars people can see: tqdm on a terminal, silent under CI or when not a TTY."""

from __future__ import annotations

import os
import sys
from typing import Any, Iterable, Optional

from tqdm.auto import tqdm


def quiet() -> bool:
    """True under CI (``CI`` set) or when stderr is not a terminal."""
    return bool(os.environ.get("CI")) or not sys.stderr.isatty()


def progress(iterable: Optional[Iterable[Any]] = None, *, desc: str, total: Optional[int] = None,
             unit: str = "frame") -> Any:
    """``tqdm`` over ``iterable`` (rate in ``unit``/s); disabled when :func:`quiet`."""
    return tqdm(iterable, desc=desc, total=total, unit=unit, disable=quiet(), dynamic_ncols=True,
                leave=False)
