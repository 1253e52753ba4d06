"""Trainer hooks and EMA snapshots: the training clock leaves the hooks' time out.

Real trainings of a small regression net on CPU; the hooks do real work (sleeping stands
in for an evaluation whose cost must not be counted, so the excluded time is known).
"""

from __future__ import annotations

import time

import pytest
import torch

from flowkit.train import TrainConfig, Trainer, list_checkpoints, load_checkpoint
from flowkit.train.hooks import EMASnapshots, load_snapshots, snapshot_name, snapshot_paths


def _mse(model, batch, g):
    x, y = batch
    return ((model(x) - y) ** 2).mean()


def _data(n=64):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(n, 3, generator=g)
    return x, x @ torch.tensor([[1.0], [-2.0], [0.5]])


def _cfg(**kw):
    base = dict(epochs=4, batch_size=16, lr=1e-2, device="cpu", progress=False, seed=0)
    base.update(kw)
    return TrainConfig(**base)


def test_the_training_clock_stops_while_hooks_run():
    pause = 0.05
    seen = []

    def slow_hook(trainer):
        seen.append(trainer.train_seconds)
        time.sleep(pause)

    result = Trainer(torch.nn.Linear(3, 1), _mse, _data(), _cfg(), hooks=[slow_hook]).fit()
    steps = result.steps
    assert steps == 16 and len(seen) == steps
    assert result.hook_seconds >= steps * pause
    # everything the fit call spent is either training or hooks
    assert result.train_seconds + result.hook_seconds == pytest.approx(result.wall_seconds, abs=0.05)
    assert result.train_seconds < result.wall_seconds - steps * pause * 0.9
    # the clock a hook reads only moves with training, never backwards
    assert all(b > a for a, b in zip(seen, seen[1:]))
    assert seen[-1] <= result.train_seconds


def test_snapshots_hold_the_ema_weights_at_each_interval(tmp_path):
    trainer = Trainer(
        torch.nn.Linear(3, 1), _mse, _data(), _cfg(epochs=5), hooks=[EMASnapshots(tmp_path / "snaps", every_epochs=2)]
    )
    result = trainer.fit()
    snaps = load_snapshots(tmp_path / "snaps", weights=True)
    # every 2 epochs of 4 steps, plus the last step
    assert [(s["step"], s["epoch"]) for s in snaps] == [(8, 2.0), (16, 4.0), (20, 5.0)]
    assert [p.name for _, p in snapshot_paths(tmp_path / "snaps")] == [snapshot_name(s) for s in (8, 16, 20)]
    times = [s["train_seconds"] for s in snaps]
    assert times == sorted(times) and 0 < times[-1] <= result.train_seconds
    final = trainer.ema_model.state_dict()
    assert all(torch.equal(snaps[-1]["ema"][k], final[k]) for k in final)
    assert not torch.equal(snaps[0]["ema"]["weight"], final["weight"])  # taken earlier in training


def test_every_steps_and_an_untouched_folder_without_snapshots(tmp_path):
    Trainer(
        torch.nn.Linear(3, 1), _mse, _data(), _cfg(epochs=1), hooks=[EMASnapshots(tmp_path / "s", every_steps=3)]
    ).fit()
    assert [s["step"] for s in load_snapshots(tmp_path / "s")] == [3, 4]
    assert load_snapshots(tmp_path / "missing") == []


def test_a_resumed_run_continues_the_clock_of_its_checkpoint(tmp_path):
    cfg = _cfg(checkpoint_every=8, keep_last=5)
    Trainer(torch.nn.Linear(3, 1), _mse, _data(), cfg, run_dir=tmp_path / "run").fit()
    ckpts = dict(list_checkpoints(tmp_path / "run" / "checkpoints"))
    at8 = load_checkpoint(ckpts[8])["train_seconds"]
    assert 0 < at8 < load_checkpoint(ckpts[16])["train_seconds"]
    ckpts[16].unlink()  # as if killed after step 8's checkpoint
    seen = {}
    resumed = Trainer(
        torch.nn.Linear(3, 1),
        _mse,
        _data(),
        cfg,
        run_dir=tmp_path / "run",
        hooks=[lambda t: seen.setdefault(t.step, t.train_seconds)],
    )
    result = resumed.fit(resume=True)
    assert min(seen) == 9 and seen[9] > at8
    assert result.train_seconds > at8 and result.wall_seconds < result.train_seconds


def test_bad_hooks_and_intervals_are_named():
    with pytest.raises(TypeError, match=r"hooks\[1\] must be callable"):
        Trainer(torch.nn.Linear(3, 1), _mse, _data(), _cfg(), hooks=[lambda t: None, "nope"])
    with pytest.raises(ValueError, match="exactly one of every_epochs and every_steps"):
        EMASnapshots("x")
    with pytest.raises(ValueError, match="exactly one"):
        EMASnapshots("x", every_epochs=1, every_steps=1)
    with pytest.raises(ValueError, match="every_steps must be a positive integer, got 0"):
        EMASnapshots("x", every_steps=0)
    with pytest.raises(ValueError, match="every_epochs must be a positive integer"):
        EMASnapshots("x", every_epochs=True)


def test_every_epochs_needs_map_style_data(tmp_path):
    x, y = _data()
    batches = ((x[i : i + 16], y[i : i + 16]) for i in range(0, 64, 16))  # an iterable: no epoch length
    trainer = Trainer(
        torch.nn.Linear(3, 1),
        _mse,
        batches,
        _cfg(epochs=None, max_steps=3),
        hooks=[EMASnapshots(tmp_path, every_epochs=1)],
    )
    with pytest.raises(ValueError, match="every_epochs needs map-style data"):
        trainer.fit()


def test_snapshots_leave_the_training_bitwise_unchanged(tmp_path):
    from helpers import same_weights

    torch.manual_seed(0)
    plain = torch.nn.Linear(3, 1)
    torch.manual_seed(0)
    snapped = torch.nn.Linear(3, 1)
    Trainer(plain, _mse, _data(), _cfg()).fit()
    Trainer(snapped, _mse, _data(), _cfg(), hooks=[EMASnapshots(tmp_path, every_steps=1)]).fit()
    assert same_weights(plain, snapped)
