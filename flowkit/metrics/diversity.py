"""Diversity and multimodality (Guo et al., Action2Motion; used by ACTOR, MDM, DSDFM).

Diversity: mean Euclidean distance of S_d = 200 random pairs of feature vectors.
Multimodality: for each class, mean distance of S_l = 20 random pairs with that label;
averaged over classes.

Pairs are of two DIFFERENT samples: the first members are drawn without replacement, the
second uniformly among the other samples (of the same class for multimodality). Peers
(ACTOR) draw both members with replacement, so a pair can be one sample twice
(distance 0), which biases the estimate down by about 1/N. Needing S_d distinct first
members makes "too few samples" an error instead of a silently degenerate estimate.
"""

from __future__ import annotations

from typing import Any, Optional

import torch

from flowkit.checks import check_positive_int
from flowkit.metrics._common import features, int_labels, make_generator


def _pairs(n: int, num_pairs: int, g: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    first = torch.randperm(n, generator=g)[:num_pairs]
    # a uniform draw among the n - 1 others: shift by 1..n-1 modulo n
    second = (first + 1 + torch.randint(0, n - 1, (num_pairs,), generator=g)) % n
    return first, second


def diversity(
    x: Any,
    num_pairs: int = 200,
    generator: Optional[torch.Generator] = None,
    seed: Optional[int] = None,
) -> float:
    """Mean distance between ``num_pairs`` random pairs of distinct rows of ``x``.

    Args:
        x: (N, D) features, N >= num_pairs.
        num_pairs: S_d (paper: 200).
        generator / seed: randomness (default seed 0).

    Returns:
        The mean pair distance.

    Example:
        >>> round(diversity(torch.eye(300) * 3.0), 4)  # every pair is 3 * sqrt(2) apart
        4.2426
    """
    x = features(x, "x")
    check_positive_int(num_pairs, "num_pairs")
    n = x.shape[0]
    if n < max(num_pairs, 2):
        raise ValueError(f"diversity with num_pairs={num_pairs} needs at least {max(num_pairs, 2)} samples, got {n}")
    g = make_generator(generator, seed)
    i, j = _pairs(n, num_pairs, g)
    return float((x[i] - x[j]).norm(dim=1).mean())


def multimodality(
    x: Any,
    labels: Any,
    num_pairs: int = 20,
    num_classes: Optional[int] = None,
    generator: Optional[torch.Generator] = None,
    seed: Optional[int] = None,
) -> float:
    """Mean over classes of the mean distance of ``num_pairs`` same-label pairs.

    Args:
        x: (N, D) features.
        labels: (N,) integer class of each row.
        num_pairs: S_l per class (paper: 20); every class needs >= num_pairs samples.
        num_classes: if given, every class 0..num_classes-1 must be present (a missing
            class is an error, not silently skipped); otherwise the classes present count.
        generator / seed: randomness (default seed 0).

    Returns:
        Multimodality.

    Example:
        >>> x = torch.cat([torch.eye(40)[:20], 2 * torch.eye(40)[20:]])
        >>> round(multimodality(x, torch.tensor([0] * 20 + [1] * 20)), 4)  # (sqrt 2 + 2 sqrt 2) / 2
        2.1213
    """
    x = features(x, "x")
    labels = int_labels(labels, x.shape[0])
    check_positive_int(num_pairs, "num_pairs")
    present = torch.unique(labels)
    if num_classes is not None:
        check_positive_int(num_classes, "num_classes")
        if int(present.max()) >= num_classes:
            raise ValueError(f"labels contain class {int(present.max())} >= num_classes={num_classes}")
        missing = sorted(set(range(num_classes)) - set(present.tolist()))
        if missing:
            raise ValueError(f"multimodality: classes {missing} have no samples (num_classes={num_classes})")
    g = make_generator(generator, seed)
    per_class = []
    for c in present.tolist():
        rows = torch.nonzero(labels == c).flatten()
        if rows.numel() < max(num_pairs, 2):
            raise ValueError(
                f"multimodality with num_pairs={num_pairs} needs at least {max(num_pairs, 2)} samples of class {c}, "
                f"got {rows.numel()}"
            )
        i, j = _pairs(rows.numel(), num_pairs, g)
        per_class.append((x[rows[i]] - x[rows[j]]).norm(dim=1).mean())
    return float(torch.stack(per_class).mean())
