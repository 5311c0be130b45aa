"""The one error type for bad input; the command line turns it into exit code 2."""

from __future__ import annotations


class InputError(Exception):
    """Bad input: a file, the line in it (when known) and what is wrong and why.

    ``str(err)`` is ``FILE:LINE: message`` (or ``FILE: message`` without a line), the form the
    command line prints after ``pcbgantry: error:``.
    """

    def __init__(self, message: str, path: str | None = None, line: int | None = None):
        super().__init__(message)
        self.message = message
        self.path = path
        self.line = line

    def __str__(self) -> str:
        where = ""
        if self.path:
            where = f"{self.path}:{self.line}: " if self.line else f"{self.path}: "
        return where + self.message

    def at(self, path: str | None = None, line: int | None = None) -> "InputError":
        """The same error with a location filled in where it had none."""
        return InputError(self.message, self.path or path, self.line or line)
