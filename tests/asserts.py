"""Assertions shared by the tests."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

import pytest

from meshedup.core.errors import InputError


@contextmanager
def raises_bug(match: str) -> Iterator[None]:
    """A broken invariant inside the code (a wrong shape between two of its own arrays, an
    unclamped prediction): a plain ValueError, so a stage ends with a traceback and status 1,
    never an :class:`InputError` (status 2, "bad input")."""
    with pytest.raises(ValueError, match=match) as e:
        yield
    assert not isinstance(e.value, InputError), f"a bug reported as bad input: {e.value!r}"
