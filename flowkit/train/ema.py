"""Exponential moving average of a model's weights (the weights used for sampling)."""

from __future__ import annotations

import copy

import torch


class EMA:
    """Keeps ``ema = d * ema + (1 - d) * weights`` after every optimizer step.

    Buffers (e.g. batch-norm statistics) are copied, not averaged. With ``warmup`` the
    decay used at step s is min(decay, (1 + s) / (10 + s)), so a short run's EMA is not
    stuck near the random initialisation.

    Example:
        >>> net = torch.nn.Linear(2, 2)
        >>> ema = EMA(net, decay=0.9)
        >>> ema.update(net, step=0)
        >>> ema.model.weight.requires_grad
        False
    """

    def __init__(self, model: torch.nn.Module, decay: float = 0.999, warmup: bool = True) -> None:
        self.decay = decay
        self.warmup = warmup
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)

    def decay_at(self, step: int) -> float:
        if self.warmup:
            return min(self.decay, (1.0 + step) / (10.0 + step))
        return self.decay

    @torch.no_grad()
    def update(self, model: torch.nn.Module, step: int) -> None:
        d = self.decay_at(step)
        ema_params = list(self.model.parameters())
        params = [p.detach() for p in model.parameters()]
        if d == 0.0:
            torch._foreach_copy_(ema_params, params)
        else:
            torch._foreach_mul_(ema_params, d)
            torch._foreach_add_(ema_params, params, alpha=1.0 - d)
        for eb, b in zip(self.model.buffers(), model.buffers()):
            eb.copy_(b)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return self.model.state_dict()

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.model.load_state_dict(state)
