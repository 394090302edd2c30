"""Disk the experiment store takes while a campaign runs: the WAL's largest size.

Runs one model-based campaign (10 runs x 30 grasps, 200 samples each: a 3 MB store) twice,
with the store's checkpoint policy and with SQLite's defaults (checkpoint at 1000 pages, no
size limit), and prints the WAL's size after each stored grasp: its maximum and the store's
final size. Usage: python benchmarks/bench_store.py
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from graspilc import campaign
from graspilc.config import make_config
from graspilc.store import Store, writes


def largest_wal(folder: Path, name: str, autocheckpoint: int, limit: int) -> tuple[int, int, int]:
    """(grasps, largest WAL in bytes, store bytes) of one campaign under one WAL policy."""
    path = folder / f"{name}.sqlite"
    wal = folder / f"{name}.sqlite-wal"
    saved = writes.WAL_AUTOCHECKPOINT_PAGES, writes.JOURNAL_SIZE_LIMIT_BYTES
    writes.WAL_AUTOCHECKPOINT_PAGES, writes.JOURNAL_SIZE_LIMIT_BYTES = autocheckpoint, limit
    sizes: list[int] = []
    cfg = make_config(
        {"backend": "lti", "objects": ["spool"], "runs": 10, "iterations": 29, "samples": 200}
    )
    try:
        with Store(path) as db:
            campaign.start(cfg, db, lambda *_: sizes.append(wal.stat().st_size))
        return len(sizes), max(sizes), path.stat().st_size  # closed: all in the store
    finally:
        writes.WAL_AUTOCHECKPOINT_PAGES, writes.JOURNAL_SIZE_LIMIT_BYTES = saved


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for name, auto, limit in [
            ("graspilc policy", writes.WAL_AUTOCHECKPOINT_PAGES, writes.JOURNAL_SIZE_LIMIT_BYTES),
            ("SQLite defaults", 1000, -1),
        ]:
            grasps, wal, db = largest_wal(Path(tmp), name.split()[0], auto, limit)
            print(
                f"{name}: {grasps} grasps, largest WAL {wal / 1e6:.2f} MB, store {db / 1e6:.2f} MB"
            )


if __name__ == "__main__":
    main()
