"""The one exception type for errors a user can cause."""

from __future__ import annotations


class VilError(Exception):
    """A problem the user can fix: bad input, missing file, unreachable pose, ...

    The message says what is wrong and what to do. The CLI prints it without a traceback and
    exits with a non-zero code. ``stage`` names the pipeline stage that raised it, if any.
    """

    def __init__(self, message: str, *, stage: str | None = None) -> None:
        super().__init__(message)
        self.stage = stage

    def __str__(self) -> str:
        msg = super().__str__()
        return f"[{self.stage}] {msg}" if self.stage else msg
