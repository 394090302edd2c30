"""Crash-safe SQLite experiment store: campaigns, models, designs and every iteration.

One file (standard-library :mod:`sqlite3`, WAL journal, foreign keys on) holds, per
campaign, its configuration, the identified model and the design of each object and
finger, and every iteration of every learning run with its arrays. Each saved iteration
is one transaction together with its run's learning memory, so a campaign killed at any
moment (``SIGKILL`` included) loses at most the iteration in flight, and
:meth:`Store.done` and :meth:`Store.run_state` let it continue exactly where it stopped.

Arrays are stored as little-endian float64 BLOBs next to their length and round-trip
bit for bit. An iteration is keyed by (campaign, object, finger, run, iteration); saving
the same key twice is an error (:class:`~graspilc.errors.StoreError`), never a silent
overwrite, so a resume that skips the done set can neither lose nor duplicate an
iteration.

The error norm of an iteration is the Euclidean 2-norm of its stored error array, the
definition used throughout graspilc; :meth:`Store.iteration_stats` recomputes it from
the stored arrays so a campaign's printed summary can be reproduced from the store.

A store is opened with :class:`Store` (``with Store(path) as store: ...``; by default
:data:`DEFAULT_STORE_PATH`). It is built in layers, one module each, each using only
those before it: :mod:`graspilc.store.records` (the records it writes and returns, and
their array encoding), :mod:`graspilc.store.file` (the SQLite file: schema, opening
checks, error translation, campaign locks), :mod:`graspilc.store.queries` (every query
and the long-form export: what a store opened read-only answers) and
:mod:`graspilc.store.writes` (opening a store, and every write).
"""

from graspilc.store.writes import CAMPAIGN_STATUSES, DEFAULT_STORE_PATH, Store

__all__ = ["DEFAULT_STORE_PATH", "CAMPAIGN_STATUSES", "Store"]
