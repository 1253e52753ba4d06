"""Dataclasses for what flows between couplers, objectives, samplers and the trainer."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Protocol

import torch


class DriftModel(Protocol):
    """The network contract: ``model(z, t, cond=None)`` with ``t`` of shape (B,).

    For flow objectives the output is a velocity (the drift of dz = v dt, t = 1 noise,
    t = 0 data); for score objectives it is grad log p_t(z).
    """

    def __call__(self, z: torch.Tensor, t: torch.Tensor, cond: Optional[torch.Tensor] = None) -> torch.Tensor: ...


@dataclass
class Batch:
    """A coupled minibatch: data ``z0`` (t = 0), noise ``z1`` (t = 1), rows matched.

    ``cond`` holds per-row conditioning (class labels as a LongTensor, or None).
    """

    z0: torch.Tensor
    z1: torch.Tensor
    cond: Optional[torch.Tensor] = None

    def to(self, device: torch.device | str) -> "Batch":
        cond = None if self.cond is None else self.cond.to(device)
        return Batch(self.z0.to(device), self.z1.to(device), cond)


@dataclass
class LossOutput:
    """What an objective returns: the scalar to backpropagate plus float metrics to log."""

    loss: torch.Tensor
    metrics: dict[str, float] = field(default_factory=dict)


@dataclass
class SampleResult:
    """What a sampler returns from :meth:`flowkit.samplers.Sampler.run`.

    Attributes:
        samples: generated batch at t = 0, same shape as the input noise.
        nfe: number of model evaluations used.
        trajectory: (K, B, ...) states along the path when recorded (first row is the
            input noise, last row equals ``samples``), else None.
        times: (K,) times of the trajectory rows, else None.
    """

    samples: torch.Tensor
    nfe: int
    trajectory: Optional[torch.Tensor] = None
    times: Optional[torch.Tensor] = None
