"""Files written whole or not at all: the one writer of every export.

:func:`written_atomically` gives a temporary file beside the target and moves it into
place only once the writer has finished, so a full disk, a damaged stored array or a
crash leaves neither half a file nor a changed old one. Missing folders of the target
are created; a path that cannot hold a file (a folder, a file where a folder should be)
is refused before anything is written.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from graspilc.errors import StoreError

__all__ = ["written_atomically"]


def _check_target(path: Path) -> None:
    """Refuse a target that cannot become a file, before any folder is made."""
    if path.is_dir():
        raise StoreError(
            f"export {path}: expected a file name, found a folder; "
            f"give a file inside it, e.g. {path / ('export' + (path.suffix or '.csv'))}"
        )
    for folder in path.parents:
        if folder.exists():
            if not folder.is_dir():
                raise StoreError(
                    f"export {path}: expected {folder} to be a folder (missing folders are "
                    "created), found a file; choose another path or move that file away"
                )
            return


@contextmanager
def written_atomically(path: Path) -> Iterator[Path]:
    """A temporary file beside ``path`` that replaces it only if the block succeeds.

    Parameters
    ----------
    path : Path
        The file to write. Missing folders are created; an existing file is replaced
        only once the block has finished without an error.

    Yields
    ------
    Path
        The temporary file to write (hidden, same folder, same suffix, which
        :func:`scipy.io.savemat` needs to keep ``.mat``).

    Raises
    ------
    StoreError
        The path is a folder or lies below a file, or the folder, the temporary file or
        the move fails (an ``OSError`` of the block included); the temporary file is
        removed and the old file, if any, is untouched.
    """
    _check_target(path)
    partial = path.with_name(f".{path.stem}.partial{path.suffix}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        yield partial
        os.replace(partial, path)
    except OSError as exc:
        if isinstance(exc, StoreError):
            raise
        raise StoreError(
            f"cannot write export {path}: {exc.strerror or exc}; nothing was written (an "
            "older file there is untouched): check the folder's permissions and free "
            "space, or choose another path"
        ) from exc
    finally:
        partial.unlink(missing_ok=True)
