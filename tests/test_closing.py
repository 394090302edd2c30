"""One life cycle: a hand, the store and the emulated chip are closed on leaving ``with``."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from graspilc.closing import Closing
from graspilc.hands.base import Hand, Reading
from graspilc.store import Store


class CountingHand(Hand):
    """A hand that only counts its releases (the base class's close releases)."""

    def __init__(self) -> None:
        self.released = 0

    def reset(self, seed: int | None = None) -> Reading:
        return Reading(0.0, np.zeros(5), np.zeros(5))

    def step(self, servo_deg: npt.ArrayLike) -> Reading:
        return Reading(0.0, np.zeros(5), np.asarray(servo_deg, dtype=float))

    def release(self) -> None:
        self.released += 1


def test_a_hand_is_its_own_context_and_released_once_whatever_happens() -> None:
    hand = CountingHand()
    with hand as entered:
        assert entered is hand
        assert hand.released == 0
    assert hand.released == 1
    with pytest.raises(KeyError, match="in flight"), hand:
        raise KeyError("in flight")  # not swallowed
    assert hand.released == 2


def test_the_store_is_closed_on_leaving_and_an_error_goes_through(tmp_path: Path) -> None:
    with Store(tmp_path / "s.sqlite") as store:
        assert isinstance(store, Store)
        assert store.campaigns() == []
    with pytest.raises(sqlite3.ProgrammingError, match="closed"):
        store._conn.execute("SELECT 1")
    with pytest.raises(ValueError, match="in flight"), Store(tmp_path / "s.sqlite") as again:
        raise ValueError("in flight")
    with pytest.raises(sqlite3.ProgrammingError, match="closed"):
        again._conn.execute("SELECT 1")


def test_an_error_of_close_chains_the_one_in_flight() -> None:
    class Failing(Closing):
        def close(self) -> None:
            raise OSError("cannot close")

    with pytest.raises(OSError, match="cannot close") as info, Failing():
        raise KeyError("in flight")
    assert isinstance(info.value.__context__, KeyError)


def test_a_resource_without_close_cannot_be_made() -> None:
    class Forgetful(Closing):
        pass

    with pytest.raises(TypeError, match="abstract method.*close"):
        Forgetful()  # type: ignore[abstract]
