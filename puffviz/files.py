"""Writing files safely: every output of puffviz appears complete or not at all.

:func:`atomic_path` hands out a temporary name in the destination's folder (same suffix, so that writers which go
by the suffix, such as ffmpeg or VTK, still work) and renames it over the destination only when the block ends
without an error; an error or Ctrl-C removes it and leaves an older file of that name untouched. The rename is
atomic on one file system, so a reader (a resumed sweep, ParaView following a .pvd) never sees half a file.

:func:`writable_folder` checks a destination before any work starts, so that a long run never ends with
"cannot write there".
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


class OutputError(ValueError):
    """A destination that cannot be written; the message names the path and the reason."""


def writable_folder(path, create: bool = True) -> Path:
    """``path`` as a folder where files can be written (created if ``create``); OutputError if not."""
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{str(folder)!r} is a file, not a folder")
    try:
        if create:
            folder.mkdir(parents=True, exist_ok=True)
        elif not folder.is_dir():
            raise OutputError(f"the folder {str(folder)!r} does not exist")
        fd, probe = tempfile.mkstemp(prefix=".puffviz-write-test-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise OutputError(f"cannot write to {str(folder)!r}: {err.strerror or err}") from None
    return folder


@contextlib.contextmanager
def atomic_path(destination, durable: bool = False):
    """Yield a temporary path beside ``destination``; rename it to ``destination`` when the block succeeds.

    The file gets the permissions a plain ``open()`` would give (mkstemp's are owner-only). ``durable``: flush it to
    the disk before the rename (results that a crash must not lose).
    """
    destination = Path(destination)
    fd, name = tempfile.mkstemp(prefix=f".{destination.stem}.", suffix=f".partial{destination.suffix}",
                                dir=destination.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        if durable:
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)
        os.replace(tmp, destination)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path
