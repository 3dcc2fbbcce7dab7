"""The exceptions of oacmab, in one hierarchy.

``OacmabError`` is the root. ``UserError`` marks a mistake of the caller (a bad config, a
results directory of another sweep, an unwritable path, a damaged file): the command line
reports it as one line ``oacmab: error: ...`` with exit status 2 and no traceback. Anything
else that escapes is a bug and keeps its traceback (exit status 1).

Argument validation in the numerical core raises the built-in ``ValueError`` / ``TypeError``
(naming the argument), as NumPy and SciPy do; the classes below that are also ``ValueError``
can be caught either way.
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "ConvergenceError",
    "ConvergenceWarning",
    "OacmabError",
    "ResultsError",
    "StorageError",
    "UserError",
]


class OacmabError(Exception):
    """Root of every exception oacmab raises on purpose."""


class UserError(OacmabError):
    """A mistake of the caller, reported without a traceback (CLI exit status 2)."""


class ConfigError(UserError, ValueError):
    """An invalid experiment or mission configuration; the message names the field."""


class ResultsError(UserError):
    """A results directory that is missing, damaged or of another sweep; says which and why."""


class StorageError(UserError, OSError):
    """A filesystem failure (permissions, full disk, read-only) naming the path."""


class ConvergenceError(OacmabError, ArithmeticError):
    """A numerical solve that did not reach its tolerance; nothing was changed."""


class ConvergenceWarning(RuntimeWarning):
    """A numerical solve stopped at its iteration cap (results may be inaccurate)."""
