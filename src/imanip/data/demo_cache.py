"""Demos recorded once per (skill, count, seed, layout) and loaded from the cache after that."""

from __future__ import annotations

import json
from pathlib import Path

from ..console import log
from .dataset import LEGACY_BUFFER, KeyframeDataset
from .recording import record_skill


def prepare_datasets(skills, demos: int, data_dir: str | Path, seed: int = 0, keyframes: str = "waypoints",
                     variations_per_scene: int = 1, recovery=None, variation_order: str = "drawn",
                     workers: int = 1) -> dict:
    """Record ``demos`` demos per skill once; later calls load them from ``data_dir``.
    ``variations_per_scene`` > 1 records each scene in that many variations, ``recovery``
    (a :class:`~imanip.data.recovery.RecoveryConfig`) adds recovery samples,
    ``variation_order="cycled"`` names variation ``seed % count`` in each scene
    (:func:`~imanip.data.recording.record_skill`); each in a folder of its own. ``workers``
    processes attempt seeds side by side (the same demos are kept)."""

    out = {}
    for skill in skills:
        path = cache_folder(skill, demos, data_dir, seed, keyframes=keyframes, variations_per_scene=variations_per_scene,
                            recovery=recovery, variation_order=variation_order)
        if (path / "meta.json").is_file():
            if (path / LEGACY_BUFFER).is_dir():
                # Our own cache in the pickled layout older versions wrote: record it anew.
                log(f"{path} was recorded in the older TorchRL-buffer layout: re-recording")
            else:
                ds = KeyframeDataset.load(path)
                if ds.meta.get("keyframe_source", "heuristic") == keyframes:
                    log(f"demos of {skill}: {path.resolve()} ({len(ds)} samples, cached)")
                    out[skill] = ds
                    continue
                log(f"{path} holds {ds.meta.get('keyframe_source', 'heuristic')} keyframes, not {keyframes}: "
                    "re-recording")
        log(f"recording {demos} demos of {skill} -> {path}")
        samples, meta, stats = record_skill(skill, demos, seed=seed, keyframes=keyframes,
                                            variations_per_scene=variations_per_scene, recovery=recovery,
                                            variation_order=variation_order, workers=workers)
        KeyframeDataset(samples, meta).save(path, overwrite=True)
        log(f"  {json.dumps(stats.summary())}")
        out[skill] = KeyframeDataset.load(path)
    return out


def cache_folder(skill: str, demos: int, data_dir: str | Path, seed: int = 0, keyframes: str = "waypoints",
                 variations_per_scene: int = 1, recovery=None, variation_order: str = "drawn") -> Path:
    """The folder :func:`prepare_datasets` keeps these demos in (what ``imanip train --data`` takes)."""
    # Datasets from before keyframe sources existed were labelled by the heuristic.
    suffix = "" if keyframes == "waypoints" else f"_{keyframes}"
    paired = "" if variations_per_scene == 1 else f"_{variations_per_scene}perscene"
    detours = "" if recovery is None else f"_recovery{recovery.per_keyframe}"
    order = "" if variation_order == "drawn" else f"_{variation_order}"
    return Path(data_dir) / f"{skill}_{demos}demos{paired}{detours}{order}_seed{seed}{suffix}"
