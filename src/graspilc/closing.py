"""The one life cycle of every resource of graspilc: closed on leaving a ``with`` block.

A hand, the emulated chip and its firmware emulator, and the experiment store each hold
something to free (a connection, a process, a file). :class:`Closing` gives them the same
``with`` behaviour, so each class only says what :meth:`Closing.close` frees.
"""

from __future__ import annotations

import abc
from types import TracebackType
from typing import Self

__all__ = ["Closing"]


class Closing(abc.ABC):
    """A resource that :meth:`close` frees, closed on leaving a ``with`` block.

    ``with resource as r`` binds the resource itself. Leaving the block, normally or by an
    exception, calls :meth:`close`; an exception in flight is never swallowed (an error
    of :meth:`close` itself, raised then, chains it). A class that must not close on an
    error (e.g. one that only tries to release) overrides ``__exit__``.
    """

    __slots__ = ()

    @abc.abstractmethod
    def close(self) -> None:
        """Free what the resource holds."""

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
