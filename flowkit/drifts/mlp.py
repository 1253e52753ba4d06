"""``mlp``: a drift network for vectors (B, D) with sinusoidal time and optional class input.

The time t (B,) goes through a sinusoidal embedding and a small MLP; a class label (or the
null class) adds its embedding to it. That conditioning vector is added, through its own
linear map, to the pre-activation of every hidden layer, so time reaches every layer
directly instead of only through the input (which matters for drifts that change a lot
with t, e.g. random-coupling flow matching).
"""

from __future__ import annotations

from typing import Any, Literal, Optional, Union

import torch
from torch import nn

from flowkit.checks import check_positive_int, check_tensor
from flowkit.drifts._registry import register
from flowkit.drifts.base import (
    ClassEmbedding,
    NumClasses,
    SinusoidalTimeEmbedding,
    check_drift_inputs,
    normalize_num_classes,
)

_ACTIVATIONS = {"silu": nn.SiLU, "gelu": nn.GELU, "relu": nn.ReLU, "tanh": nn.Tanh}


class ConditionEmbedding(nn.Module):
    """(t (B,), cond (B,) / (B, K) | None) -> (B, out_dim): time embedding plus class embedding.

    Shared by the ``mlp`` and ``transformer`` drifts.

    Args:
        time_dim: width of the sinusoidal features (even).
        out_dim: width of the returned vector.
        num_classes: number of classes, a tuple of class counts (one per categorical
            factor), or None for an unconditional model. Label ``num_classes`` (per
            factor: its count) is the null class (classifier-free guidance).
    """

    def __init__(self, time_dim: int, out_dim: int, num_classes: Optional[NumClasses] = None) -> None:
        super().__init__()
        self.time = nn.Sequential(
            SinusoidalTimeEmbedding(time_dim), nn.Linear(time_dim, out_dim), nn.SiLU(), nn.Linear(out_dim, out_dim)
        )
        self.num_classes = num_classes
        self.classes = None if num_classes is None else ClassEmbedding(num_classes, out_dim)

    def forward(self, t: torch.Tensor, cond: Optional[torch.Tensor], dtype: torch.dtype) -> torch.Tensor:
        emb = self.time(t.to(dtype))
        if self.classes is None:
            if cond is not None:
                raise ValueError("cond was given but the model was built without num_classes (unconditional)")
            return emb
        return emb + self.classes(cond, t.shape[0], t.device)


def check_num_classes(num_classes: Any) -> Optional[NumClasses]:
    """None, a positive int or a tuple of positive ints (raises ValueError naming ``num_classes``)."""
    return normalize_num_classes(num_classes)


@register("mlp")
class MLPDrift(nn.Module):
    """MLP drift ``v(z, t, cond)`` for inputs of shape (B, dim).

    Args:
        dim: size of each input vector.
        hidden: width of the hidden layers.
        depth: number of hidden layers (>= 1).
        time_dim: width of the sinusoidal time features (even, >= 2).
        num_classes: classes for conditioning: an int (``cond`` (B,)), a tuple of class
            counts for several factors (``cond`` (B, K), e.g. action and style), or None;
            label ``num_classes`` (per factor: its count; or ``cond=None``) is the null class.
        activation: "silu", "gelu", "relu" or "tanh".

    Example:
        >>> import torch, flowkit
        >>> net = flowkit.drifts.build("mlp", dim=2, hidden=32)
        >>> net(torch.randn(5, 2), torch.rand(5)).shape
        torch.Size([5, 2])
    """

    def __init__(
        self,
        dim: int,
        hidden: int = 256,
        depth: int = 3,
        time_dim: int = 64,
        num_classes: Union[int, tuple, list, None] = None,
        activation: Literal["silu", "gelu", "relu", "tanh"] = "silu",
    ) -> None:
        super().__init__()
        self.dim = check_positive_int(dim, "dim")
        check_positive_int(hidden, "hidden")
        check_positive_int(depth, "depth")
        if isinstance(time_dim, bool) or not isinstance(time_dim, int) or time_dim < 2 or time_dim % 2:
            raise ValueError(f"time_dim must be an even integer >= 2, got {time_dim!r}")
        if activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}")
        self.num_classes = check_num_classes(num_classes)
        self.embed = ConditionEmbedding(time_dim, hidden, self.num_classes)
        self.inp = nn.Linear(dim, hidden)
        self.layers = nn.ModuleList(nn.Linear(hidden, hidden) for _ in range(depth - 1))
        # one matrix maps the conditioning vector to an additive shift per hidden layer
        self.cond_proj = nn.Linear(hidden, depth * hidden)
        self.act = _ACTIVATIONS[activation]()
        self.out = nn.Linear(hidden, dim)
        self.depth, self.hidden = depth, hidden

    def forward(self, z: torch.Tensor, t: torch.Tensor, cond: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Drift at (z, t).

        Args:
            z: (B, dim) states.
            t: (B,) times in [0, 1].
            cond: (B,) integer labels in [0, num_classes], (B, K) for K factors, or None.

        Returns:
            (B, dim) drift.
        """
        check_tensor(z, "z", min_dim=2, finite=False)
        check_drift_inputs(z, t, (self.dim,))
        shifts = self.cond_proj(self.act(self.embed(t, cond, z.dtype))).chunk(self.depth, dim=-1)
        h = self.act(self.inp(z) + shifts[0])
        for layer, shift in zip(self.layers, shifts[1:]):
            h = self.act(layer(h) + shift)
        return self.out(h)
