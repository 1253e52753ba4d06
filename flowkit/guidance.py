"""Classifier-free guidance: train the null class, then mix conditional and null outputs.

Training: :class:`CondDropout` wraps any flowkit objective and replaces each row's
condition by its null index with probability ``p`` before the objective sees the batch.
The coin flips come from the generator the objective is called with (the trainer's
seeded per-step generator), so a resumed run draws the same flips bitwise, and under
``torchrun`` each rank flips the one-process coins of its rows (:func:`flowkit.rng.draw`).
With several categorical factors (``cond`` of shape (B, K), e.g. action and style) every
factor is dropped on its own coin, so the network learns every partly-null condition too.

Sampling: :class:`GuidedModel` wraps any ``model(z, t, cond)`` into another one,

    v = v_null + w (v_cond - v_null),

so every flowkit sampler uses it unchanged. For a flow objective ``v`` is the velocity;
for a score objective it is the score (the guided score of Ho & Salimans 2021). The null
row drops every factor at once, so with action and style the guidance is with respect to
both together. ``w = 1`` is plain conditional sampling: the wrapper then makes exactly
the one conditional call (bitwise the unguided result); ``w = 0`` is unconditional.

Example:
    >>> import torch, flowkit.drifts
    >>> from flowkit.guidance import GuidedModel
    >>> net = flowkit.drifts.build("mlp", dim=2, hidden=16, num_classes=3)
    >>> guided = GuidedModel(net, scale=2.0, num_classes=3)
    >>> z, t, y = torch.randn(4, 2), torch.rand(4), torch.tensor([0, 1, 2, 0])
    >>> v = guided(z, t, y)
    >>> torch.allclose(v, 2 * net(z, t, y) - net(z, t, None), atol=1e-6)
    True
"""

from __future__ import annotations

import math
from typing import Any, Callable, Optional

import torch
from torch import nn

from flowkit.drifts.base import NumClasses, normalize_num_classes, null_condition
from flowkit.rng import draw
from flowkit.types import Batch


def check_guidance_scale(scale: Any, name: str = "guidance") -> float:
    """A finite, non-negative guidance scale as a float (ValueError naming ``name`` otherwise).

    Example:
        >>> check_guidance_scale(1.5)
        1.5
    """
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale < 0:
        raise ValueError(
            f"{name} must be a finite number >= 0 (1 = plain conditional, 0 = unconditional), got {scale!r}"
        )
    return float(scale)


def drop_condition(
    cond: torch.Tensor, p: float, num_classes: NumClasses, generator: Optional[torch.Generator] = None
) -> torch.Tensor:
    """Replace each entry of ``cond`` by its factor's null index with probability ``p``.

    Args:
        cond: (B,) labels, or (B, K) label rows for ``num_classes`` a K-tuple.
        p: drop probability in [0, 1]; 0 returns ``cond`` itself and draws nothing.
        num_classes: class count(s); a factor's null index is its count.
        generator: source of the coin flips (the trainer's seeded objective generator).

    Returns:
        A new tensor shaped like ``cond`` (or ``cond`` itself when ``p == 0``).

    Example:
        >>> drop_condition(torch.tensor([[1, 2], [0, 3]]), 1.0, (4, 5)).tolist()
        [[4, 5], [4, 5]]
    """
    if p == 0:
        return cond
    null = null_condition(num_classes, cond.shape[0], cond.device)
    if null.shape != cond.shape:
        raise ValueError(f"cond has shape {tuple(cond.shape)} but num_classes={num_classes} needs {tuple(null.shape)}")
    device = generator.device if generator is not None else cond.device
    coin = draw(torch.rand, cond.shape, generator, device=device).to(cond.device) < p
    return torch.where(coin, null, cond.long())


class CondDropout:
    """Wrap an objective so that conditions are dropped to the null class with probability ``p``.

    Args:
        objective: any ``objective(model, batch, generator) -> LossOutput``.
        p: drop probability per factor and row, in [0, 1).
        num_classes: the drift's class count(s) (int or tuple), which fix the null indices.

    Batches without a condition pass through untouched.

    Example:
        >>> import torch, flowkit.objectives, flowkit.drifts
        >>> from flowkit.types import Batch
        >>> obj = CondDropout(flowkit.objectives.build("derode"), 0.1, num_classes=3)
        >>> net = flowkit.drifts.build("mlp", dim=2, hidden=16, num_classes=3)
        >>> b = Batch(torch.randn(8, 2), torch.randn(8, 2), torch.zeros(8, dtype=torch.long))
        >>> obj(net, b, torch.Generator().manual_seed(0)).loss.dim()
        0
    """

    def __init__(self, objective: Callable, p: float, num_classes: NumClasses) -> None:
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 <= p < 1.0:
            raise ValueError(f"cond_dropout must be a probability in [0, 1), got {p!r}")
        num_classes = normalize_num_classes(num_classes)
        if num_classes is None:
            raise ValueError("cond_dropout needs the model's num_classes (the run is unconditional)")
        self.objective = objective
        self.p = float(p)
        self.num_classes = num_classes

    def __call__(self, model: Callable, batch: Any, generator: Optional[torch.Generator] = None) -> Any:
        if isinstance(batch, Batch) and batch.cond is not None and self.p > 0:
            batch = Batch(batch.z0, batch.z1, drop_condition(batch.cond, self.p, self.num_classes, generator))
        return self.objective(model, batch, generator)

    def __repr__(self) -> str:
        return f"CondDropout({self.objective!r}, p={self.p}, num_classes={self.num_classes})"


class GuidedModel(nn.Module):
    """``model(z, t, cond)`` with classifier-free guidance of strength ``scale``.

    Args:
        model: the conditional network (drift or score), ``cond=None`` meaning null.
        scale: w >= 0; 1 = the model itself, 0 = its null-class output.
        num_classes: the model's class count(s). When given, the conditional and null
            rows go through one batched forward pass of 2B rows; when None, two calls
            (the second with ``cond=None``).

    Returns (forward):
        ``v_null + w (v_cond - v_null)``, shaped like ``z``; rows without a condition
        (``cond=None``) get the plain model output.
    """

    def __init__(self, model: Callable, scale: float, num_classes: Optional[NumClasses] = None) -> None:
        super().__init__()
        self.model = model
        self.scale = check_guidance_scale(scale)
        self.num_classes = normalize_num_classes(num_classes)

    def forward(self, z: torch.Tensor, t: torch.Tensor, cond: Optional[torch.Tensor] = None) -> torch.Tensor:
        if cond is None or self.scale == 1.0:
            return self.model(z, t, cond)
        if self.num_classes is None:
            v_cond, v_null = self.model(z, t, cond), self.model(z, t, None)
        else:
            null = null_condition(self.num_classes, z.shape[0], cond.device)
            v_cond, v_null = self.model(torch.cat([z, z]), torch.cat([t, t]), torch.cat([cond.long(), null])).chunk(2)
        return v_null + self.scale * (v_cond - v_null)


__all__ = ["CondDropout", "GuidedModel", "check_guidance_scale", "drop_condition"]
