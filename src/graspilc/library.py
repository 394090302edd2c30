"""The grasp library: the best learned feedforward a store holds, and warm starts from it.

For each backend, object, finger and force, the library keeps the feedforward of the
stored grasp with the smallest error norm (validated by that grasp), with the model
identified for it and its provenance. ``graspilc run --warm-start`` copies the entries
into the new campaign's configuration, so the campaign does not depend on the source
store afterwards and a resume starts its runs from the same numbers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from graspilc.config import CampaignConfig, WarmEntry, WarmStart
from graspilc.errors import ConfigError
from graspilc.store import Store

__all__ = ["FORCE_STEP_N", "entries", "held_force", "warm_start"]

FORCE_STEP_N = 0.01
"""References whose held forces differ by less than this are the same force (N)."""


def entries(store: Store, campaign_id: int | None = None) -> list[WarmEntry]:
    """The library of a store (or of one of its campaigns): one entry per backend, object,
    finger and held force, the best over every campaign; sorted by those."""
    infos = [store.campaign(campaign_id)] if campaign_id is not None else store.campaigns()
    best: dict[tuple[str, str, str, int], WarmEntry] = {}
    where = Path(store.path).resolve()
    for info in sorted(infos, key=lambda i: i.id):
        backend = str(info.config.get("backend", "mujoco"))
        pairs = dict.fromkeys((r.object, r.finger) for r in store.runs(info.id))
        for obj, finger in pairs:
            it = store.best_grasp(info.id, obj, finger)
            model = store.model(info.id, obj, finger)
            if it is None or model is None or not np.any(it.feedforward):
                continue  # nothing learned yet (a cold iteration 0 is no feedforward)
            entry = WarmEntry(
                object=obj,
                finger=finger,
                source=f"{where} campaign {info.id}, run {it.run}, iteration {it.iteration}",
                backend=backend,  # type: ignore[arg-type]
                dt=float(model.dt),
                reference=[float(x) for x in it.reference],
                feedforward=[float(x) for x in it.feedforward],
                error_norm=float(it.error_norm),
                plant_num=[float(x) for x in model.num],
                plant_den=[float(x) for x in model.den],
            )
            key = (backend, obj, finger, round(held_force(entry) / FORCE_STEP_N))
            if key not in best or entry.error_norm < best[key].error_norm:
                best[key] = entry
    return [best[k] for k in sorted(best)]


def held_force(entry: WarmEntry) -> float:
    """The force an entry's reference holds at its end (N)."""
    return entry.reference[-1]


def warm_start(store: Store, config: CampaignConfig, campaign_id: int | None) -> WarmStart:
    """The entries a campaign may start from: the library's (or one campaign's) on this
    campaign's backend, trial length and fingers.

    Raises
    ------
    ConfigError
        Nothing in the source matches, with what it holds and what to do.
    """
    where = f"campaign {campaign_id}" if campaign_id is not None else "the library"
    found = entries(store, campaign_id)
    usable = [
        e
        for e in found
        if e.backend == config.backend
        and len(e.feedforward) == config.samples
        and e.finger in config.fingers
    ]
    if not usable:
        held = sorted({(e.backend, e.finger, len(e.feedforward)) for e in found})
        raise ConfigError(
            f"--warm-start: {where} of {store.path} holds no learned feedforward for the "
            f"{config.backend} backend, {config.samples} samples and fingers "
            f"{config.fingers}; it holds (backend, finger, samples) {held or 'nothing'}: "
            "warm-start from a campaign on the same hand, or start cold"
        )
    return WarmStart(entries=usable)
