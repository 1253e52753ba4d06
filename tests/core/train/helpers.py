"""Tiny models, data and objectives shared by the trainer tests."""

from __future__ import annotations

import torch

from flowkit.train import TrainConfig
from flowkit.types import LossOutput


def tiny_data(n: int = 96, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, 2, generator=g) * 0.5 + 1.0


def tiny_model(hidden: int = 16, seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(3, hidden), torch.nn.Tanh(), torch.nn.Linear(hidden, 2))


def fm_objective(model, batch, generator):
    """Conditional flow matching on a coupled Batch, t drawn from the trainer's generator."""
    t = torch.rand(batch.z0.shape[0], generator=generator)
    zt = (1 - t[:, None]) * batch.z0 + t[:, None] * batch.z1
    v = model(torch.cat([zt, t[:, None]], 1))
    return LossOutput(((v - (batch.z1 - batch.z0)) ** 2).mean(), {"t_mean": float(t.mean())})


def cfg(**kw) -> TrainConfig:
    base = dict(
        max_steps=12,
        batch_size=16,
        device="cpu",
        progress=False,
        tensorboard=False,
        prefetch_coupling=False,
        log_every=1,
    )
    base.update(kw)
    return TrainConfig(**base)


class IdentityCoupler:
    """Independent pairing (keeps z1's order): the minimal coupler contract."""

    def pair(self, z0, z1, y0=None, generator=None):
        return (z0, z1) if y0 is None else (z0, z1, y0)


def same_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
