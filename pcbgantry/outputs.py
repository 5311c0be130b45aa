"""Writing output files safely: to a temporary name beside the target, then an atomic rename.

A command computes everything first and writes last, so a failure leaves no half-written file
and, for a new output directory, no directory at all.
"""

from __future__ import annotations

import io
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Iterable


def check_output_dir(path: str | os.PathLike) -> None:
    """Raise InputError, before any work, if ``path`` cannot be an output directory: it is a
    file, or the nearest part of it that exists is not a directory this process may write in."""
    from .errors import InputError

    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError("is a file, not a directory (OUTDIR is a directory, made if missing)", str(p))
    d = p
    while not d.exists() and d != d.parent:
        d = d.parent
    if not d.is_dir():
        raise InputError(f"{d} is a file: the directory cannot be made", str(p))
    if not os.access(d, os.W_OK | os.X_OK):
        raise InputError(f"{d} is not writable", str(p))


def check_output_file(path: str | os.PathLike) -> None:
    """As check_output_dir, for an output file: not a directory, its directory writable."""
    from .errors import InputError

    p = Path(path)
    if p.is_dir():
        raise InputError("is a directory, not a file", str(p))
    check_output_dir(p.parent if str(p.parent) else ".")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_with(path: str | os.PathLike, write) -> None:
    """Call ``write(binary_file)`` on a temporary file beside ``path``, then rename it over
    ``path``; on any error the temporary file is removed and ``path`` is untouched. The file gets
    the usual permissions (0666 less the umask), not mkstemp's 0600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


class StagedFile:
    """An output file being written (by this process or a child it forks) under a temporary
    name beside ``path`` (whose directory exists), with the usual permissions: ``commit()``
    renames it into place, ``discard()`` removes it. (A large table written by a child straight
    into its file: not through a memory file this process then copies, 0.5 s for the 450 MB of
    a 2.5 M-move plan.)"""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.fd, self.tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp",
                                             dir=self.path.parent)
        os.fchmod(self.fd, 0o666 & ~_umask())
        self.done = False

    def open(self):
        """A buffered binary file on the temporary file (its own descriptor)."""
        return os.fdopen(os.dup(self.fd), "wb", buffering=1 << 20)

    def _close(self) -> None:
        fd, self.fd = self.fd, None
        if fd is not None:
            os.close(fd)

    def commit(self) -> Path:
        self._close()
        os.replace(self.tmp, self.path)
        self.done = True
        return self.path

    def discard(self) -> None:
        if self.done:
            return
        self.done = True
        self._close()
        try:
            os.unlink(self.tmp)
        except FileNotFoundError:
            pass

    def __del__(self):
        self.discard()


class Staging:
    """StagedFiles of one output directory, which is made (with its parents) for the first;
    ``discard()`` removes them all and the directories made, so a failure leaves nothing."""

    def __init__(self, outdir: str | os.PathLike):
        self.outdir = Path(outdir)
        self.files: list[StagedFile] = []
        self.made: list[Path] = []  # outermost first

    def file(self, name: str) -> StagedFile:
        if not self.made and not self.outdir.is_dir():
            missing = [d for d in (self.outdir, *self.outdir.parents) if not d.exists()]
            for d in reversed(missing):
                d.mkdir()
                self.made.append(d)
        f = StagedFile(self.outdir / name)
        self.files.append(f)
        return f

    def discard(self) -> None:
        for f in self.files:
            f.discard()
        for d in reversed(self.made):
            try:
                d.rmdir()
            except OSError:
                break  # something else is there now


def write_bytes_atomic(path: str | os.PathLike, data) -> None:
    """``data``: bytes-like, or an object with ``write_to(binary_file)`` (parallel.MemoryFile)."""
    write_with(path, data.write_to if hasattr(data, "write_to") else (lambda fh: fh.write(data)))


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    write_bytes_atomic(path, text.encode("utf-8"))


def json_text(data) -> str:
    return json.dumps(data, indent=2, sort_keys=False, allow_nan=False) + "\n"


def figure_png(fig, tight: bool = True) -> bytes:
    """The figure as PNG (and closed). ``tight`` crops to what is drawn, at the cost of drawing
    twice: figures whose margins are set need not."""
    buf = io.BytesIO()
    # zlib level 1: a fifth of the default's time for files about a third larger
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight" if tight else None,
                pil_kwargs={"compress_level": 1})
    plt = sys.modules.get("matplotlib.pyplot")
    if plt is not None:
        plt.close(fig)  # a pyplot figure stays in pyplot's list until closed; others are not in it
    return buf.getvalue()


def write_all(outdir: str | os.PathLike, files: Iterable[tuple[str, object]]) -> list[Path]:
    """Write every (name, content) into ``outdir``, each atomically; content is text, bytes, a
    function that writes the path itself (atomically) or a StagedFile (already written: renamed
    into place; if writing fails first, it is discarded). Returns the paths."""
    files = list(files)
    out = []
    try:
        for name, content in files:
            p = Path(outdir) / name
            if isinstance(content, StagedFile):
                if content.path != p:
                    raise ValueError(f"{name}: staged as {content.path}")
                content.commit()
            elif callable(content):
                p.parent.mkdir(parents=True, exist_ok=True)
                content(p)
            elif isinstance(content, str):
                write_text_atomic(p, content)
            else:
                write_bytes_atomic(p, content)
            out.append(p)
    except BaseException:
        for _, content in files:
            if isinstance(content, StagedFile):
                content.discard()
        raise
    return out
