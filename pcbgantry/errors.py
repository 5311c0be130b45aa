"""The one error type for bad input; the command line turns it into exit code 2.

Also the one place where a message becomes the line the command line prints: ``quote_path``
and ``one_line`` keep it on one line whatever a file name or a file's bytes hold.
"""

from __future__ import annotations

import os


def quote_path(path) -> str:
    """``path`` as it goes in a message: as it is, or, when it holds a character that is not
    printable (a newline, a tab, an escape, an undecodable byte), quoted as a Python string
    literal (``'a\\nb.gbr'``), so the message stays one line and says which file exactly."""
    s = os.fsdecode(path) if isinstance(path, (bytes, os.PathLike)) else str(path)
    return s if s.isprintable() else repr(s)


def one_line(text: str) -> str:
    """``text`` with every character that is not printable (line breaks, tabs, control bytes)
    written as its escape (``\\n``, ``\\x01``), so it prints as one line."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class InputError(Exception):
    """Bad input: a file, the line in it (when known) and what is wrong and why.

    ``str(err)`` is ``FILE:LINE: message`` (or ``FILE: message`` without a line), the form the
    command line prints after ``pcbgantry: error:``; a file name that is not printable is quoted
    (``quote_path``).
    """

    def __init__(self, message: str, path: str | None = None, line: int | None = None):
        super().__init__(message)
        self.message = message
        self.path = path
        self.line = line

    def __str__(self) -> str:
        where = ""
        if self.path:
            p = quote_path(self.path)
            where = f"{p}:{self.line}: " if self.line else f"{p}: "
        return where + self.message

    def at(self, path: str | None = None, line: int | None = None) -> "InputError":
        """The same error with a location filled in where it had none."""
        return InputError(self.message, self.path or path, self.line or line)
