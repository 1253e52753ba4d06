"""Pools of real windows for :mod:`flowkit_motion.eval.protocol`, and the draws from them.

A pool is ``windows_per_clip`` random windows of every clip of a split, with their
evaluator features, logits and labels; it is fixed per seed and cached on disk (and the
last few in memory), so every repeat and every row of an evaluation draws from the same
windows. The draws: a label-stratified subset of a sample file, and ``counts[c]`` windows
of each class c from a pool.

Example:
    >>> import torch
    >>> stratified_counts(torch.tensor([10, 30]), 8)
    tensor([2, 6])
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np
import torch

from flowkit_motion.data import cache_dir
from flowkit_motion.data.cache import atomic_save_npz, load_cached_npz
from flowkit_motion.eval.evaluator import MotionEvaluator

POOL_VERSION = 1


def _pool_cache_path(ev: MotionEvaluator, clips: Any, split: str, per_clip: int, seed: int) -> Optional[Path]:
    key = json.dumps(
        [
            POOL_VERSION,
            ev.checksum,
            clips.dataset,
            split,
            clips.cache_file,
            list(clips.names),
            per_clip,
            seed,
            ev.length,
        ]
    )
    h = hashlib.sha256(key.encode()).hexdigest()[:20]
    return cache_dir() / "eval-features" / f"{ev.name}-{split}-{h}.npz"


def real_pool(
    ev: MotionEvaluator, clips: Any, split: str, per_clip: int = 3, seed: int = 0, use_cache: bool = True
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Features, logits and labels of ``per_clip`` random windows of every clip.

    Window w of all clips is ``clips.windows(length, "random", rng)`` with one numpy
    Generator seeded by ``seed`` (w = 0 .. per_clip-1 in turn). Results are cached under
    cache_dir()/eval-features keyed by evaluator checksum, clip list and seed.
    """
    path = _pool_cache_path(ev, clips, split, per_clip, seed) if use_cache else None
    if path is not None and str(path) in _MEMORY:
        return _MEMORY[str(path)]
    cached = load_cached_npz(path, ("features", "logits", "labels")) if path is not None else None
    if cached is not None:
        out = tuple(torch.from_numpy(cached[k]) for k in ("features", "logits", "labels"))
        _remember(str(path), out)
        return out
    rng = np.random.default_rng(seed)
    feats, logits, labels = [], [], []
    for _ in range(per_clip):
        x, y = clips.windows(ev.length, mode="random", rng=rng)
        f, lg = ev.features_and_logits(x)
        feats.append(f)
        logits.append(lg)
        labels.append(torch.from_numpy(y))
    f, lg, y = torch.cat(feats), torch.cat(logits), torch.cat(labels)
    if path is not None:
        atomic_save_npz(path, features=f.numpy(), logits=lg.numpy(), labels=y.numpy())
        _remember(str(path), (f, lg, y))
    return f, lg, y


_MEMORY: dict[str, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = {}


def reconstructed_pool(
    evs: list[MotionEvaluator],
    clips: Any,
    per_clip: int,
    seed: int,
    reconstruct: Callable[[np.ndarray], np.ndarray],
    batch_size: int = 512,
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Features and logits of :func:`real_pool`'s windows (same seed, same order) after ``reconstruct``.

    Args:
        evs: evaluators to score the reconstructions with (the first one's length is used).
        clips: the clips the pool was drawn from.
        per_clip, seed: as given to :func:`real_pool`.
        reconstruct: (N, T, J, 3) motions -> (N, T, J, 3) motions (e.g. a VQ-VAE round trip).
        batch_size: windows per ``reconstruct`` call.

    Returns:
        One ``(features, logits)`` per evaluator, row-aligned with ``real_pool(ev, clips, ...,
        per_clip, seed)``.
    """
    rng = np.random.default_rng(seed)
    out: list[tuple[list[torch.Tensor], list[torch.Tensor]]] = [([], []) for _ in evs]
    for _ in range(per_clip):
        x, _ = clips.windows(evs[0].length, mode="random", rng=rng)
        for s in range(0, len(x), batch_size):
            xr = np.asarray(reconstruct(x[s : s + batch_size]), dtype=np.float32)
            if xr.shape != x[s : s + batch_size].shape:
                raise ValueError(
                    f"reconstruct returned shape {xr.shape} for windows of shape {x[s : s + batch_size].shape}"
                )
            for ev, (feats, logits) in zip(evs, out):
                f, lg = ev.features_and_logits(xr)
                feats.append(f)
                logits.append(lg)
    return [(torch.cat(f), torch.cat(lg)) for f, lg in out]


def _remember(key: str, value: tuple[torch.Tensor, torch.Tensor, torch.Tensor]) -> None:
    # a few pools (train + test of one or two evaluators) cover an ablation's repeated calls
    if len(_MEMORY) >= 8:
        _MEMORY.pop(next(iter(_MEMORY)))
    _MEMORY[key] = value


def stratified_counts(counts: torch.Tensor, n: int) -> torch.Tensor:
    """Split n over classes proportionally to ``counts`` (largest remainder; sums to n)."""
    share = counts.double() * n / counts.sum()
    out = share.floor().long()
    rest = n - int(out.sum())
    if rest:
        order = torch.argsort(share - out.double(), descending=True, stable=True)
        out[order[:rest]] += 1
    return out


def subsample(labels: Optional[torch.Tensor], total: int, n: int, g: torch.Generator) -> torch.Tensor:
    """n of ``total`` samples; labelled files keep their label proportions (stratified)."""
    if total == n:
        return torch.arange(total)
    if labels is None:
        return torch.randperm(total, generator=g)[:n]
    counts = stratified_counts(torch.bincount(labels), n)
    picks = []
    for c, k in enumerate(counts.tolist()):
        rows = torch.nonzero(labels == c).flatten()
        picks.append(rows[torch.randperm(rows.numel(), generator=g)[:k]])
    return torch.cat(picks)


def draw_matched(
    pool_labels: torch.Tensor, counts: torch.Tensor, g: torch.Generator, what: str, notes: list[str]
) -> torch.Tensor:
    """Indices into the pool with ``counts[c]`` rows of each class c (without replacement when possible)."""
    out = []
    for c, k in enumerate(counts.tolist()):
        if k == 0:
            continue
        rows = torch.nonzero(pool_labels == c).flatten()
        if rows.numel() == 0:
            raise ValueError(f"{what}: class {c} is needed {k} times but has no clips")
        if k <= rows.numel():
            pick = rows[torch.randperm(rows.numel(), generator=g)[:k]]
        else:
            msg = f"{what}: class {c} needs {k} windows but the pool has {rows.numel()}; drawn with replacement"
            if msg not in notes:
                notes.append(msg)
            pick = rows[torch.randint(0, rows.numel(), (k,), generator=g)]
        out.append(pick)
    return torch.cat(out)
