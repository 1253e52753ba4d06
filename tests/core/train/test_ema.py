from __future__ import annotations

import pytest
import torch

from flowkit.train import EMA


@pytest.mark.parametrize("warmup", [False, True])
def test_ema_matches_the_closed_form_sum(warmup):
    net = torch.nn.Linear(3, 1)
    w0 = net.weight.detach().clone()
    ema = EMA(net, decay=0.9, warmup=warmup)
    g = torch.Generator().manual_seed(0)
    history = []
    for step in range(20):
        with torch.no_grad():
            net.weight.copy_(torch.randn(1, 3, generator=g))
        history.append(net.weight.detach().clone())
        ema.update(net, step)
    # ema_k = prod(d) w0 + sum_i (1 - d_i) prod_{j > i} d_j w_i, with d_i the decay of step i
    decays = [min(0.9, (1 + s) / (10 + s)) if warmup else 0.9 for s in range(20)]
    expected = w0.double()
    for d, w in zip(decays, history):
        expected = d * expected + (1 - d) * w.double()
    assert torch.allclose(ema.model.weight.double(), expected, atol=1e-6)
    assert not ema.model.weight.requires_grad and not ema.model.training
