"""The two kinds of error a user can fix, and how a stage reports them (``pipeline/_stage.py``).

- :class:`InputError`: bad input, a params key or value, an input file or store that is
  missing, corrupt or inconsistent. The message names the file or key. Every module's own
  error class derives from it (``ConfigError``, ``KittiFormatError``, ``StoreError``,
  ``DataError``, ``MetricsError``, ...). A stage prints one line and exits with status 2
  (``FileNotFoundError``, a missing input file, too).
- :class:`EnvironmentUnavailable`: this machine lacks something a stage needs (no headless
  OpenGL platform, a render backend that cannot start); the message says what to install or
  which setting to choose instead. A stage prints one line and exits with status 3.

Anything else is a bug: the stage ends with Python's traceback and status 1, whatever its type
(a ``ValueError`` from a wrong shape, a torch ``RuntimeError``). ``MESHEDUP_TRACEBACK=1`` prints
the traceback for the two kinds above too (the exit status stays 2 or 3).
"""

from __future__ import annotations


class InputError(ValueError):
    """Bad input the user can fix (params, files, stores); the message names the file or key."""


class EnvironmentUnavailable(RuntimeError):
    """A library, device or platform this machine lacks; the message says how to get round it."""
