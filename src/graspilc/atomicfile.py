"""Files written whole or not at all, never through a link: the one writer of every file.

Every file graspilc writes (exports, reports, comparisons, films and their sidecars,
calibrations) goes through :func:`written_atomically` or :func:`written_into`:

- the content is written in a private folder (``mkdtemp``: mode 0700, a random name,
  created exclusively) beside the target, so no one can put a link where the writer
  opens its file, and a predictable temporary name is never used;
- it is moved into place only once the writer has finished (``os.replace`` on the same
  file system), so a full disk, a damaged stored array, a crash or Ctrl+C leaves
  neither half a file nor a changed old one;
- a target is replaced only if it is a regular file (checked with ``lstat``: a symbolic
  link, a device, a FIFO or a socket there is refused, and the rename replaces the
  name, never what a link points to); a target given with ``keep`` (a file the user
  did not name, e.g. a film's sidecar) is never replaced: it is put in place with
  ``os.link``, which fails if the name exists.

Missing folders of the target are created (and removed again if the write fails); a
path that cannot hold a file (a folder, a file where a folder should be) is refused
before anything is written.
"""

from __future__ import annotations

import errno
import os
import shutil
import stat
import tempfile
from collections.abc import Collection, Iterator, Sequence
from contextlib import contextmanager, suppress
from pathlib import Path

from graspilc.errors import StoreError

__all__ = ["written_atomically", "written_together", "written_into", "check_target"]

_KINDS = {
    stat.S_IFLNK: "a symbolic link",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFIFO: "a FIFO (named pipe)",
    stat.S_IFSOCK: "a socket",
    stat.S_IFDIR: "a folder",
}


def _kind(mode: int) -> str:
    return _KINDS.get(stat.S_IFMT(mode), "not a regular file")


def check_target(path: Path, what: str = "file", *, keep: bool = False) -> None:
    """Refuse a target that cannot or must not become this file, before anything is written.

    Parameters
    ----------
    path : Path
        The file to write.
    what : str
        What it is, for the message (``"export"``, ``"report page"``, ...).
    keep : bool
        An existing file there is refused too (the user did not ask to replace it).

    Raises
    ------
    StoreError
        ``path`` is a folder, a link, a device, a FIFO or a socket, lies below a file,
        or exists while ``keep`` is set.
    """
    try:
        mode = os.lstat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):  # a new name (or below a file: below)
        mode = None
    except OSError as exc:
        raise StoreError(
            f"cannot write {what} {path}: {exc.strerror or exc}; choose another path"
        ) from None
    if mode is not None and stat.S_ISDIR(mode):
        raise StoreError(
            f"{what} {path}: expected a file name, found a folder; give a file inside it, "
            f"e.g. {path / ('export' + (path.suffix or '.csv'))}"
        )
    if mode is not None and not stat.S_ISREG(mode):
        raise StoreError(
            f"{what} {path}: expected a regular file or a new name, found {_kind(mode)}; "
            "graspilc never writes through a link nor over a device: give another path"
        )
    if mode is not None and keep:
        raise StoreError(
            f"{what} {path}: the file exists and graspilc was not asked to replace it; "
            "move it away or choose another path"
        )
    _check_folders(path, path.parents, what)


def _check_folders(path: Path, folders: Sequence[Path], what: str) -> None:
    """Refuse a path below a file: the deepest existing one of ``folders`` must be a folder."""
    for folder in folders:
        if folder.exists():
            if not folder.is_dir():
                raise StoreError(
                    f"{what} {path}: expected {folder} to be a folder (missing folders are "
                    "created), found a file; choose another path or move that file away"
                )
            return


def _make_folders(folder: Path) -> list[Path]:
    """Create the missing folders of ``folder``; returns those created, deepest first."""
    missing = []
    for f in (folder, *folder.parents):
        if f.exists():
            break
        missing.append(f)
    for f in reversed(missing):
        f.mkdir(mode=0o777)
    return missing


def _place(staged: Path, target: Path, what: str, keep: bool) -> None:
    """Move a finished file into place: a new name, or over a regular file unless ``keep``."""
    check_target(target, what, keep=keep)
    if keep:
        try:
            os.link(staged, target)  # fails if the name exists: never replaces
        except OSError as exc:
            if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP):
                raise
            os.rename(staged, target)  # no hard links here: checked just above
        return
    os.replace(staged, target)  # replaces the name, never what a link points to


def _failed(what: str, path: Path, exc: OSError) -> StoreError:
    return StoreError(
        f"cannot write {what} {path}: {exc.strerror or exc}; nothing was written (an older "
        "file there is untouched): check the folder's permissions and free space, or "
        "choose another path"
    )


@contextmanager
def written_together(
    paths: Sequence[Path], what: str = "file", keep: Collection[Path] = ()
) -> Iterator[list[Path]]:
    """Files in a private temporary folder, moved into place together once the block succeeds.

    Parameters
    ----------
    paths : sequence of Path
        The files to write (in one folder or several); placed in this order.
    what : str
        What they are, for messages.
    keep : collection of Path
        Targets that must not replace an existing file (refused before the block runs).

    Yields
    ------
    list of Path
        One file to write per target, each with its target's name (a writer that picks
        the format from the suffix, such as :func:`scipy.io.savemat`, keeps it).

    Raises
    ------
    StoreError
        A target is refused (:func:`check_target`), or a folder, a file or the move
        fails (an ``OSError`` of the block included); the temporary files are removed
        and the old files, if any, are untouched.
    """
    paths = [Path(p) for p in paths]
    kept = {Path(p) for p in keep}
    for p in paths:
        check_target(p, what, keep=p in kept)
    made: list[Path] = []
    stages: dict[Path, Path] = {}
    current = paths[0] if paths else Path()
    done = False
    try:
        try:
            for p in paths:
                current = p
                made += _make_folders(p.parent)
                if p.parent not in stages:
                    stages[p.parent] = Path(tempfile.mkdtemp(prefix=".graspilc-", dir=p.parent))
            staged = [stages[p.parent] / p.name for p in paths]
            yield staged
            for s, p in zip(staged, paths, strict=True):
                current = p
                _place(s, p, what, p in kept)
            done = True
        except OSError as exc:
            if isinstance(exc, StoreError):
                raise
            raise _failed(what, current, exc) from exc
    finally:
        for folder in stages.values():
            shutil.rmtree(folder, ignore_errors=True)
        if not done:
            for f in made:
                with suppress(OSError):
                    f.rmdir()


@contextmanager
def written_atomically(path: Path, what: str = "export", keep: bool = False) -> Iterator[Path]:
    """A temporary file that replaces ``path`` only if the block succeeds.

    Parameters
    ----------
    path : Path
        The file to write. Missing folders are created; an existing regular file is
        replaced only once the block has finished without an error (never, if ``keep``).
    what : str
        What it is, for messages.
    keep : bool
        Refuse an existing file at ``path`` instead of replacing it.

    Yields
    ------
    Path
        The temporary file to write (in a private folder beside ``path``, same name).

    Raises
    ------
    StoreError
        As :func:`written_together`.
    """
    with written_together([Path(path)], what, [Path(path)] if keep else []) as (staged,):
        yield staged


@contextmanager
def written_into(
    folder: Path, what: str = "file", last: Sequence[str] = ("index.html",)
) -> Iterator[Path]:
    """A private temporary folder whose files are moved into ``folder`` once the block succeeds.

    For writers of many files (a report's figures and its page): a crash or Ctrl+C
    midway leaves ``folder`` as it was. Files are moved in name order, those named in
    ``last`` at the end (a page appears only once its figures are there); each replaces
    only a regular file of the same name (:func:`check_target`). A folder that already
    holds a link, a device, a FIFO or a socket is refused before the block runs.

    Raises
    ------
    StoreError
        ``folder`` is a file or lies below one, a file there is a link or a device, or
        a write or move fails.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise StoreError(f"{what} {folder}: expected a folder, found a file; give a folder")
    _check_folders(folder, folder.parents, what)
    if folder.is_dir():  # refused before any work: the folder already holds a link or device
        for entry in folder.iterdir():
            if not (entry.is_dir() and not entry.is_symlink()):
                check_target(entry, what)
    made: list[Path] = []
    done = False
    stage: Path | None = None
    try:
        try:
            made = _make_folders(folder)
            stage = Path(tempfile.mkdtemp(prefix=".graspilc-", dir=folder))
            yield stage
            names = sorted(stage.iterdir(), key=lambda p: (p.name in last, p.name))
            for f in names:
                check_target(folder / f.name, what)
            for f in names:
                _place(f, folder / f.name, what, keep=False)
            done = True
        except OSError as exc:
            if isinstance(exc, StoreError):
                raise
            raise _failed(what, folder, exc) from exc
    finally:
        if stage is not None:
            shutil.rmtree(stage, ignore_errors=True)
        if not done:
            for f in made:
                with suppress(OSError):
                    f.rmdir()
