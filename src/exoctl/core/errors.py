"""One error base for every program of exoctl, and the exit codes in one place.

Exit codes (exoctl, exoctld, exo-motorsim): 0 done; 1 refused or failed (the reason on
one line); 2 bad usage, bad input or a bad config file; 3 the daemon (or the bus)
cannot be reached.
"""

from __future__ import annotations

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_UNREACHABLE = 0, 1, 2, 3


class ExoError(Exception):
    """A one-line failure a program reports and exits with `code` on."""

    default_code = EXIT_FAILED

    def __init__(self, message: str, code: int | None = None) -> None:
        super().__init__(message)
        self.code = self.default_code if code is None else code


class UsageError(ExoError, ValueError):
    """Bad input: an argument, a value, a file the user named."""

    default_code = EXIT_USAGE
