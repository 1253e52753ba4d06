"""flowkit.rng: the ranks' slices of a global draw are the one-process draw's rows."""

from __future__ import annotations

import pytest
import torch

from flowkit.guidance import drop_condition
from flowkit.objectives.base import draw_logit_normal, draw_uniform
from flowkit.rng import RankGenerator, draw
from flowkit.samplers.base import randn_like

SEED = 1234


def _ranks(world: int) -> list[RankGenerator]:
    gens = []
    for rank in range(world):
        g = RankGenerator("cpu", rank, world)
        g.manual_seed(SEED + 1 + rank)
        g.global_stream.manual_seed(SEED)
        gens.append(g)
    return gens


def _one() -> torch.Generator:
    return torch.Generator().manual_seed(SEED)


@pytest.mark.parametrize("world", [2, 3])
def test_every_helper_returns_the_rows_of_the_one_process_draw(world):
    n = 4  # rows per rank
    z = torch.zeros(n * world, 3, 2)
    cond = torch.zeros(n * world, 2, dtype=torch.long)

    def helpers(g, rows):
        # one objective's sequence of draws: the same order on every rank
        return [
            draw_uniform(rows, g, torch.device("cpu"), torch.float32, low=0.1, high=1.0),
            draw_logit_normal(rows, g, torch.device("cpu"), torch.float64),
            randn_like(z[:rows], g),
            drop_condition(cond[:rows], 0.5, (3, 4), g),
        ]

    one = helpers(_one(), n * world)
    parts = [helpers(g, n) for g in _ranks(world)]
    for i, full in enumerate(one):
        assert torch.equal(torch.cat([p[i] for p in parts]), full), i
    assert 0 < int((one[3] == torch.tensor([3, 4])).sum()) < one[3].numel()  # some coins dropped, some not


def test_a_plain_generator_is_the_plain_draw():
    assert torch.equal(draw(torch.rand, (5, 2), _one()), torch.rand((5, 2), generator=_one()))
    assert torch.equal(draw_uniform(7, _one(), torch.device("cpu"), torch.float32), torch.rand(7, generator=_one()))
    torch.manual_seed(3)
    a = draw(torch.randn, (4,), None)
    torch.manual_seed(3)
    assert torch.equal(a, torch.randn(4))


def test_a_scalar_draw_is_shared_by_every_rank():
    values = [draw(torch.rand, (), g) for g in _ranks(2)]
    assert torch.equal(values[0], values[1]) and torch.equal(values[0], torch.rand((), generator=_one()))


def test_direct_draws_and_unsliced_batches_use_each_rank_own_stream():
    ranks = _ranks(2)
    direct = [torch.rand(8, generator=g) for g in ranks]
    assert not torch.equal(direct[0], direct[1])
    for g in ranks:
        g.sliced = False
    own = [draw(torch.rand, (8,), g) for g in ranks]
    assert not torch.equal(own[0], own[1])
    # the rank's own stream, continued, and not the global one
    assert torch.equal(own[0], torch.rand(16, generator=torch.Generator().manual_seed(SEED + 1))[8:])


def test_a_rank_outside_the_world_is_refused():
    with pytest.raises(ValueError, match="rank must lie in 0..1, got 2"):
        RankGenerator("cpu", 2, 2)
