"""Train / test splits of a dataset: deterministic, stratified by (action, style); split files.

A split is made once and committed (``flowkit_motion/data/splits/*.json``), so every
machine trains and measures on the same clips; :func:`make_split` regenerates it.

Example:
    >>> make_split(["a1", "a2", "b1", "b2"], [0, 0, 1, 1], [0, 0, 0, 0], test_fraction=0.5)
    {'train': ['a2', 'b2'], 'test': ['a1', 'b1']}
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np


def make_split(
    names: Sequence[str], contents: Sequence[int], styles: Sequence[int], test_fraction: float = 0.2, seed: int = 0
) -> Dict[str, List[str]]:
    """Deterministic split stratified by (action, style).

    Each (content, style) cell's names are sorted, shuffled with one numpy Generator
    seeded by ``seed`` (cells visited in sorted order), and the first
    round(test_fraction * n) (at least 1 when n >= 2) go to "test".
    """
    cells: Dict[Tuple[int, int], List[str]] = {}
    for n, c, s in zip(names, contents, styles):
        cells.setdefault((int(c), int(s)), []).append(n)
    gen = np.random.default_rng(seed)
    train, test = [], []
    for cell in sorted(cells):
        members = sorted(cells[cell])
        perm = gen.permutation(len(members))
        k = int(round(test_fraction * len(members)))
        if len(members) >= 2:
            k = max(k, 1)
        test += [members[i] for i in perm[:k]]
        train += [members[i] for i in perm[k:]]
    return {"train": sorted(train), "test": sorted(test)}


def split_report(
    names: Sequence[str],
    labels: Sequence[int],
    label_names: Sequence[str],
    styles: Optional[Sequence[int]] = None,
    test_fraction: float = 0.2,
    seed: int = 0,
) -> Dict:
    """:func:`make_split` plus what it could not stratify: the split-file contents.

    Stratified by (action, style) when ``styles`` is given, else by action. Every action
    with >= 2 clips lands on both sides; actions with fewer are reported in ``too_rare``
    (their single clip goes to "train").

    Args:
        names: clip names; labels: action index per clip; label_names: action names.
        styles: style index per clip, or None. test_fraction, seed: see :func:`make_split`.
    Returns:
        dict with train, test (sorted names), too_rare (action names), test_fraction, seed.

    Example:
        >>> r = split_report(["a1", "a2", "b1"], [0, 0, 1], ["a", "b"])
        >>> r["train"], r["test"], r["too_rare"]
        (['a2', 'b1'], ['a1'], ['b'])
    """
    sty = np.zeros(len(names), np.int64) if styles is None else styles
    sp = make_split(names, labels, sty, test_fraction, seed)
    counts = np.bincount(np.asarray(labels, np.int64), minlength=len(label_names)) if len(labels) else []
    rare = [label_names[i] for i, c in enumerate(counts) if 0 < c < 2]
    return dict(train=sp["train"], test=sp["test"], too_rare=rare, test_fraction=test_fraction, seed=seed)


def read_split(path: Path) -> Dict[str, List[str]]:
    """The train / test clip names of a split file (written by ``flowkit-motion data split``)."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: split file missing (write it with 'flowkit-motion data split')")
    try:
        d = json.loads(path.read_text())
        return {"train": list(d["train"]), "test": list(d["test"])}
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: not a split file ({type(exc).__name__}: {exc})") from None


__all__ = ["make_split", "read_split", "split_report"]
