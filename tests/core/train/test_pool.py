"""TrainConfig.pool_steps: k steps' batches coupled in one solve, inside the Trainer."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers import cfg, fm_objective, same_weights, tiny_data, tiny_model
from scipy.optimize import linear_sum_assignment

import flowkit
from flowkit.bench.data2d import DISTRIBUTIONS
from flowkit.train import CheckpointMismatchError, TrainConfig, Trainer, trainer_state
from flowkit.train.data import BatchSource, noise_seed, seeded_generator
from flowkit.train.pool import PooledSource, pooled_batches


class Recorder:
    """The objective of helpers.fm_objective, keeping a copy of every batch it trains on."""

    def __init__(self) -> None:
        self.batches: list[tuple[torch.Tensor, torch.Tensor]] = []

    def __call__(self, model, batch, generator):
        self.batches.append((batch.z0.clone(), batch.z1.clone()))
        return fm_objective(model, batch, generator)


def _train(data, run_dir=None, resume=False, coupler="exact_ot", **kw):
    rec = Recorder()
    trainer = Trainer(tiny_model(), rec, data, cfg(**kw), coupler=flowkit.couplers.build(coupler), run_dir=run_dir)
    trainer.fit(resume=resume)
    return trainer, rec.batches


def _noise(shape, seed, step, spe):
    """The noise a step's batch draws, from its documented seed (not through the trainer)."""
    return torch.randn(shape, generator=seeded_generator(noise_seed(seed, *divmod(step, spe))))


def _sorted_rows(x: torch.Tensor) -> torch.Tensor:
    return x[np.lexsort(x.T.numpy()[::-1])]


def test_the_pairs_of_k_steps_are_one_exact_ot_solve_over_their_batches():
    data, k, b = tiny_data(96), 4, 16  # 6 steps an epoch: the second pool spans two epochs
    _, got = _train(data, max_steps=8, pool_steps=k, batch_size=b, seed=5)
    _, unpooled = _train(data, max_steps=8, batch_size=b, seed=5)
    assert len(got) == 8
    crossed = 0
    for p in range(2):
        steps = range(p * k, (p + 1) * k)
        z0 = torch.cat([got[s][0] for s in steps])
        z1 = torch.cat([got[s][1] for s in steps])
        # each step trains on the data rows it has without a pool ...
        for s in steps:
            assert torch.equal(got[s][0], unpooled[s][0])
        # ... and the pool's noise is the steps' own draws, each row used once
        drawn = torch.cat([_noise((b, 2), 5, s, 6) for s in steps])
        assert torch.equal(_sorted_rows(z1), _sorted_rows(drawn))
        # the reference: scipy's exact assignment on the float64 squared-Euclidean cost
        a, c = z0.double(), drawn.double()
        cost = ((a[:, None, :] - c[None, :, :]) ** 2).sum(-1).numpy()
        rows, cols = linear_sum_assignment(cost)
        assert float(((a - z1.double()) ** 2).sum()) == pytest.approx(cost[rows, cols].sum(), rel=1e-12)
        if torch.unique(z0, dim=0).shape[0] == len(z0):
            assert torch.equal(z1, drawn[torch.as_tensor(cols)[np.argsort(rows)]])
        else:  # the second pool spans two epochs, so data rows repeat: equal-cost pairings tie
            assert p == 1
        # rows matched to another step's noise: the solve is over the pool, not per batch
        origin = torch.cdist(z1, drawn).argmin(1) // b
        crossed += int((origin != torch.arange(k * b) // b).sum())
    assert crossed > 0


@pytest.mark.parametrize("coupler", ["exact_ot", "random"])
def test_a_pool_of_one_step_is_the_unpooled_coupling_bitwise(coupler):
    data = (tiny_data(80), torch.arange(80) % 3)  # labels: coupled within each label
    src = BatchSource(data, 16, drop_last=False, seed=2, coupler=flowkit.couplers.build(coupler))
    pools = PooledSource(src, 1)
    for step in range(12):  # over two epochs
        want, got = src.build(*divmod(step, src.steps_per_epoch)), pools.build(step)[0]
        assert all(torch.equal(x, y) for x, y in zip((want.z0, want.z1, want.cond), (got.z0, got.z1, got.cond)))


def test_every_prefetch_mode_and_rank_split_gives_the_same_pooled_batches():
    data = (tiny_data(96), torch.arange(96) % 2)
    src = BatchSource(data, 16, seed=1, coupler=flowkit.couplers.build("exact_ot"))
    want = [b for p in range(3) for b in PooledSource(src, 3).build(p)][1:]
    for mode, workers in (("inline", 0), ("thread", 0), ("process", 2)):
        it = pooled_batches(src, 3, start_step=1, mode=mode, workers=workers, seed=0)
        got = [next(it) for _ in range(len(want))]
        it.close()
        assert all(torch.equal(g.z1, w.z1) and torch.equal(g.cond, w.cond) for g, w in zip(got, want)), mode
    # under torchrun each rank keeps its slice of the pool's global batches
    ranks = [BatchSource(data, 16, seed=1, rank=r, world_size=2, coupler=src.coupler) for r in (0, 1)]
    parts = [PooledSource(s, 3).build(1) for s in ranks]
    for whole, r0, r1 in zip(PooledSource(src, 3).build(1), *parts):
        assert torch.equal(torch.cat([r0.z1, r1.z1]), whole.z1)


def test_a_run_resumed_inside_a_pool_trains_on_the_uninterrupted_runs_pairs(tmp_path):
    data = tiny_data(96)
    whole, whole_batches = _train(data, max_steps=11, pool_steps=4, seed=3, prefetch_coupling=True)
    # the first run stops at step 6, inside the second pool; the resumed one rebuilds that pool
    _train(data, run_dir=tmp_path / "r", max_steps=6, pool_steps=4, seed=3, checkpoint_every=6)
    resumed, resumed_batches = _train(data, run_dir=tmp_path / "r", resume=True, max_steps=11, pool_steps=4, seed=3)
    assert len(resumed_batches) == 5
    for (a0, a1), (b0, b1) in zip(whole_batches[6:], resumed_batches):
        assert torch.equal(a0, b0) and torch.equal(a1, b1)
    assert same_weights(whole.model, resumed.model)
    with pytest.raises(CheckpointMismatchError, match=r"pool_steps \(checkpoint 4, now 2\)"):
        _train(data, run_dir=tmp_path / "r", resume=True, max_steps=12, pool_steps=2, seed=3)


def test_a_checkpoint_from_before_pool_steps_resumes_as_pool_steps_1():
    trainer = Trainer(tiny_model(), fm_objective, tiny_data(), cfg(), coupler=flowkit.couplers.build("exact_ot"))
    state = trainer_state.capture(trainer)
    del state["config"]["pool_steps"]
    trainer_state.restore(trainer, state)  # no mismatch
    pooled = Trainer(tiny_model(), fm_objective, tiny_data(), cfg(pool_steps=2), coupler=trainer.coupler)
    with pytest.raises(CheckpointMismatchError, match=r"pool_steps \(checkpoint 1, now 2\)"):
        trainer_state.restore(pooled, state)


def test_pools_that_cannot_work_are_refused_in_one_line():
    with pytest.raises(ValueError, match="pool_steps must be a positive integer, got 0"):
        TrainConfig(max_steps=1, pool_steps=0)
    with pytest.raises(ValueError, match="option 'pool_steps' must be int"):
        TrainConfig.from_dict({"max_steps": 1, "pool_steps": "4"})
    with pytest.raises(ValueError, match="pool_steps=3 pools the coupling of 3 steps, but the Trainer has no coupler"):
        Trainer(tiny_model(), fm_objective, tiny_data(), cfg(pool_steps=3))
    batches = [torch.randn(8, 2) for _ in range(4)]
    with pytest.raises(ValueError, match=r"pool_steps=2 needs map-style data .*iterable of batches \(list_iterator\)"):
        Trainer(
            tiny_model(), fm_objective, iter(batches), cfg(pool_steps=2), coupler=flowkit.couplers.build("exact_ot")
        )


def test_training_with_a_pool_of_4_steps_lowers_the_loss():
    torch.set_num_threads(1)
    moons = DISTRIBUTIONS["moons"](2048, torch.Generator().manual_seed(0))
    torch.manual_seed(0)
    net = flowkit.drifts.build("mlp", dim=2, hidden=64, depth=2)
    config = cfg(max_steps=300, batch_size=64, pool_steps=4, lr=3e-3, log_every=300, prefetch_coupling=True)
    losses: list[float] = []

    def objective(model, batch, generator):
        out = flowkit.objectives.build("derode")(model, batch, generator)
        losses.append(float(out.loss.detach()))
        return out

    result = Trainer(net, objective, moons, config, coupler=flowkit.couplers.build("exact_ot")).fit()
    first, last = np.mean(losses[:20]), np.mean(losses[-20:])
    assert result.steps == 300 and last < 0.5 * first, (first, last)
