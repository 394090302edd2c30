"""Files read bounded and validated: regular files only, a size limit, a nesting limit.

Every file a user hands graspilc (a campaign configuration, a study spec, an
identification log, a calibration) is read through :func:`read_bytes`: it is opened with
``O_NONBLOCK`` and checked with ``fstat`` before a byte is read, so a FIFO, a terminal
or ``/dev/zero`` is refused at once instead of blocking or filling memory, and a file
larger than the reader's limit is refused before it is read. :func:`parse_json` and
:func:`parse_toml` refuse nesting deeper than :data:`MAX_DEPTH` (no configuration of
graspilc nests more than a few levels), so a hostile file cannot exhaust the stack.
"""

from __future__ import annotations

import json
import os
import stat
import tomllib
from typing import Any, NoReturn

from graspilc.errors import DataError, GraspilcError

__all__ = [
    "MAX_DEPTH",
    "TEXT_LIMIT_BYTES",
    "read_bytes",
    "read_text",
    "nesting_depth",
    "parse_json",
    "parse_toml",
    "read_json",
    "read_toml",
]

MAX_DEPTH = 32
"""Deepest nesting of lists and tables accepted in a JSON or TOML file."""
TEXT_LIMIT_BYTES = 16 << 20
"""Default size limit of a configuration file (16 MiB: far above any real one)."""

_KINDS = {
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFIFO: "a FIFO (named pipe)",
    stat.S_IFSOCK: "a socket",
    stat.S_IFDIR: "a folder",
}


def read_bytes(
    path: str | os.PathLike[str],
    what: str,
    limit_bytes: int = TEXT_LIMIT_BYTES,
    error: type[GraspilcError] = DataError,
) -> bytes:
    """The bytes of a regular file of at most ``limit_bytes``, never blocking.

    Parameters
    ----------
    path : path-like
        The file (a link to a regular file is read as that file).
    what : str
        What the file is, for messages (``"--config"``, ``"calibration"``).
    limit_bytes : int
        Largest size accepted (bytes).
    error : type
        The graspilc error raised (a ``DataError`` unless the caller's domain has its own).

    Raises
    ------
    GraspilcError
        Of type ``error``: the file is missing or unreadable, is not a regular file (a
        folder, FIFO, device, socket), or is larger than ``limit_bytes``.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | os.O_NOCTTY)
    except OSError as exc:
        raise error(
            f"cannot read {what} {os.fspath(path)}: {exc.strerror or exc}; check the path"
        ) from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            kind = _KINDS.get(stat.S_IFMT(info.st_mode), "not a regular file")
            raise error(
                f"{what}: expected a regular file, found {kind} at {os.fspath(path)}; "
                "give the path of a file"
            )
        if info.st_size > limit_bytes:
            raise error(
                f"{what}: expected a file of at most {limit_bytes} bytes, found "
                f"{info.st_size} bytes in {os.fspath(path)}; give a smaller file"
            )
        chunks, size = [], 0
        while size <= limit_bytes:  # the file may grow while read: stop past the limit
            chunk = os.read(fd, min(1 << 20, limit_bytes + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > limit_bytes:
            raise error(
                f"{what}: expected a file of at most {limit_bytes} bytes, found more in "
                f"{os.fspath(path)} (it grew while read); give a smaller file"
            )
        return b"".join(chunks)
    except OSError as exc:
        raise error(f"cannot read {what} {os.fspath(path)}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)


def read_text(
    path: str | os.PathLike[str],
    what: str,
    limit_bytes: int = TEXT_LIMIT_BYTES,
    error: type[GraspilcError] = DataError,
    encoding: str = "utf-8",
) -> str:
    """The text of a regular file (:func:`read_bytes`), decoded; a bad byte is refused."""
    data = read_bytes(path, what, limit_bytes, error)
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        raise error(
            f"{os.fspath(path)} is not UTF-8 text (byte {exc.start}: "
            f"{data[exc.start : exc.start + 1]!r}); {what} must be UTF-8: save it as UTF-8"
        ) from None


def nesting_depth(value: Any) -> int:
    """How deeply lists and mappings nest in ``value`` (a scalar: 0), without recursion."""
    deepest, todo = 0, [(value, 1)]
    while todo:
        v, depth = todo.pop()
        children = v.values() if isinstance(v, dict) else v if isinstance(v, list) else None
        if children is None:
            continue
        deepest = max(deepest, depth)
        if depth <= MAX_DEPTH:  # deeper is refused anyway: stop counting there
            todo.extend((c, depth + 1) for c in children)
    return deepest


def _check_depth(value: Any, what: str, error: type[GraspilcError]) -> Any:
    if nesting_depth(value) > MAX_DEPTH:
        raise error(
            f"{what}: expected lists and tables nested at most {MAX_DEPTH} deep, found "
            "deeper nesting; this is not a graspilc file"
        )
    return value


def parse_json(text: str, what: str, error: type[GraspilcError] = DataError) -> Any:
    """Parse JSON text (NaN allowed, as graspilc stores it) of bounded nesting.

    Raises
    ------
    GraspilcError
        Of type ``error``: not JSON, or nested deeper than :data:`MAX_DEPTH`.
    """
    try:
        value = json.loads(text)
    except RecursionError:
        _too_deep(what, error)
    except ValueError as exc:
        raise error(f"{what} is not valid JSON: {exc}") from None
    return _check_depth(value, what, error)


def parse_toml(text: str, what: str, error: type[GraspilcError] = DataError) -> dict[str, Any]:
    """Parse TOML text of bounded nesting.

    Raises
    ------
    GraspilcError
        Of type ``error``: not TOML (the message names the line), or nested deeper than
        :data:`MAX_DEPTH`.
    """
    try:
        value = tomllib.loads(text)
    except RecursionError:
        _too_deep(what, error)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what} is not valid TOML: {exc}; fix the syntax") from None
    return _check_depth(value, what, error)


def _too_deep(what: str, error: type[GraspilcError]) -> NoReturn:
    raise error(
        f"{what}: expected lists and tables nested at most {MAX_DEPTH} deep, found nesting "
        "too deep to parse; this is not a graspilc file"
    ) from None


def read_json(
    path: str | os.PathLike[str],
    what: str,
    limit_bytes: int = TEXT_LIMIT_BYTES,
    error: type[GraspilcError] = DataError,
) -> Any:
    """A JSON file: :func:`read_text` then :func:`parse_json`."""
    return parse_json(read_text(path, what, limit_bytes, error), os.fspath(path), error)


def read_toml(
    path: str | os.PathLike[str],
    what: str,
    limit_bytes: int = TEXT_LIMIT_BYTES,
    error: type[GraspilcError] = DataError,
) -> dict[str, Any]:
    """A TOML file: :func:`read_text` then :func:`parse_toml`."""
    return parse_toml(read_text(path, what, limit_bytes, error), os.fspath(path), error)
