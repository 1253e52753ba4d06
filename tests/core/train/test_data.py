from __future__ import annotations

import pytest
import torch

import flowkit
from flowkit.train.data import BatchSource


def test_rank_slices_of_a_global_batch_are_the_single_process_batch():
    x = torch.arange(100.0)[:, None]
    single = BatchSource(x, 20, seed=3)
    ranks = [BatchSource(x, 20, seed=3, rank=r, world_size=4) for r in range(4)]
    for epoch in (0, 1):
        seen = []
        for index in range(single.steps_per_epoch):
            whole = single.build(epoch, index)
            assert torch.equal(torch.cat([r.build(epoch, index) for r in ranks]), whole)
            seen.append(whole)
        assert sorted(torch.cat(seen).flatten().tolist()) == list(range(100))
    assert not torch.equal(single.build(0, 0), single.build(1, 0))  # reshuffled per epoch


def test_bad_batching_is_refused_with_the_argument_named():
    x = torch.zeros(10, 2)
    with pytest.raises(ValueError, match="batch_size"):
        BatchSource(x, 32)
    with pytest.raises(ValueError, match="divisible"):
        BatchSource(x, 5, world_size=2)
    with pytest.raises(ValueError, match="rows"):
        BatchSource((x, torch.zeros(9)), 2)
    with pytest.raises(TypeError, match="data"):
        BatchSource(object(), 2)


def test_coupled_latent_batches_keep_shape_labels_and_are_reproducible():
    g = torch.Generator().manual_seed(0)
    z0, y = torch.randn(64, 15, 8, generator=g), torch.arange(64) % 4
    src = BatchSource((z0, y), 32, seed=1, coupler=flowkit.couplers.build("exact_ot"))
    a, b = src.build(0, 1), src.build(0, 1)
    assert a.z0.shape == a.z1.shape == (32, 15, 8)
    assert torch.equal(a.z1, b.z1) and torch.equal(a.cond, y[src.indices(0, 1)])
    assert torch.equal(a.z0, z0[src.indices(0, 1)])
