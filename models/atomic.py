"""Writes a reader never sees half done: made beside the target, then renamed into place.

Every output of a run (result records, per-cycle heightfields, plots, V-turn tables,
the state cache's index) goes through :func:`atomic_path`: the new file or folder is
built under a hidden temporary name in the target's own folder (the same file
system, so the last step is a rename), and a failure on the way leaves whatever was
at the target as it was.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path: Path, *, folder: bool = False) -> Iterator[Path]:
    """A new, empty file (or ``folder``) beside ``path`` to write into; moved over ``path``
    when the block ends without an error, removed when it raises.

    The temporary name is hidden, ``.NAME.HEX.tmp``, and a file's keeps the target's
    suffix after it (``.png`` still means PNG to a writer that goes by the name). Both
    are made with the umask's mode, like every other output (``mkstemp``/``mkdtemp``
    would make them 0600/0700, and a rename keeps the mode).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(8)}.tmp"
                         + ("" if folder else path.suffix))
    if folder:
        os.mkdir(tmp)
    else:
        os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    try:
        yield tmp
        if folder:
            replace_folder(tmp, path)
        else:
            os.replace(tmp, path)
    finally:
        if folder:
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)


def write_text(path: Path, text: str) -> None:
    """``text`` into ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def replace_folder(new: Path, path: Path) -> None:
    """Move folder ``new`` to ``path``, replacing what is there; on failure ``path`` is kept.

    A folder cannot be renamed over a non-empty one, and rmtree-then-rename would
    leave nothing at ``path`` if the rename failed: the old one is moved aside first
    (``.NAME.old-HEX``, removed once the new one is in place).
    """
    old = path.with_name(f".{path.name}.old-{secrets.token_hex(4)}")
    had = os.path.lexists(path)
    if had:
        os.replace(path, old)
    try:
        os.replace(new, path)
    except BaseException:
        if had:
            os.replace(old, path)
        raise
    if had:
        shutil.rmtree(old, ignore_errors=True)
