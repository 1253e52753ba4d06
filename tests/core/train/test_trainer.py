"""In-process promises of the Trainer: determinism, checkpoints, NaN stop, mismatch refusal."""

from __future__ import annotations

import json

import pytest
import torch
from helpers import IdentityCoupler, cfg, fm_objective, same_weights, tiny_data, tiny_model
from torch.utils.data import DataLoader, TensorDataset

from flowkit.train import (
    CheckpointMismatchError,
    NonFiniteLossError,
    Trainer,
    list_checkpoints,
    load_checkpoint,
    load_model_weights,
)
from flowkit.types import Batch


def _train(run_dir=None, resume=False, model=None, **kw):
    model = model if model is not None else tiny_model()
    trainer = Trainer(model, fm_objective, tiny_data(), cfg(**kw), coupler=IdentityCoupler(), run_dir=run_dir)
    return trainer, trainer.fit(resume=resume)


@pytest.fixture(scope="module")
def reference():
    trainer, result = _train(checkpoint_every=4)
    assert result.steps == 12
    return trainer


def test_prefetch_thread_and_worker_process_match_inline(reference):
    for kw in ({"prefetch_coupling": True, "coupling_workers": 0}, {"prefetch_coupling": True, "coupling_workers": 1}):
        trainer, _ = _train(checkpoint_every=4, **kw)
        assert same_weights(trainer.model, reference.model), kw
        assert same_weights(trainer.ema_model, reference.ema_model), kw


def test_run_folder_layout_and_config_rerunnable(tmp_path, reference):
    trainer, result = _train(tmp_path, checkpoint_every=4, keep_last=2, best_metric="loss")
    assert same_weights(trainer.model, reference.model)
    assert {p.name for p in tmp_path.iterdir()} >= {"config.toml", "version.json", "metrics.jsonl", "checkpoints"}
    assert [s for s, _ in list_checkpoints(tmp_path / "checkpoints")] == [12, 8]
    assert result.last_checkpoint.name == "ckpt-00000012.pt"
    lines = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lines] == list(range(1, 13))
    # best.pt holds the checkpoint whose interval loss was smallest
    interval = [sum(r["loss"] for r in lines[i : i + 4]) / 4 for i in (0, 4, 8)]
    best = load_checkpoint(result.best_checkpoint)
    assert best["step"] == 4 * (1 + interval.index(min(interval)))
    assert best["metrics"]["loss"] == pytest.approx(min(interval))
    # the saved config re-runs the same training
    from flowkit.train import TrainConfig

    again = Trainer(
        tiny_model(), fm_objective, tiny_data(), TrainConfig.load(tmp_path / "config.toml"), coupler=IdentityCoupler()
    )
    again.fit()
    assert same_weights(again.model, reference.model)


def test_load_model_weights_gives_the_ema(tmp_path):
    trainer, _ = _train(tmp_path)
    fresh = load_model_weights(tmp_path, tiny_model(seed=5))
    assert same_weights(fresh, trainer.ema_model)
    assert not same_weights(trainer.model, trainer.ema_model)


@pytest.mark.parametrize("damage", ["truncate", "flip"])
def test_corrupt_newest_checkpoint_is_reported_skipped_and_kept(tmp_path, reference, damage):
    _train(tmp_path, checkpoint_every=4, max_steps=8)
    newest = tmp_path / "checkpoints" / "ckpt-00000008.pt"
    raw = newest.read_bytes()
    bad = raw[: len(raw) // 2] if damage == "truncate" else raw[:-2000] + bytes([raw[-2000] ^ 0x01]) + raw[-1999:]
    newest.write_bytes(bad)
    with pytest.warns(UserWarning, match="ckpt-00000008.pt") as record:
        trainer, result = _train(tmp_path, resume=True, checkpoint_every=4)
    assert any("corrupt" in str(w.message) for w in record)
    assert same_weights(trainer.model, reference.model)  # continued from step 4, bitwise
    kept = tmp_path / "checkpoints" / "ckpt-00000008.pt.corrupt"
    assert kept.read_bytes() == bad  # reported, never overwritten
    assert load_checkpoint(tmp_path / "checkpoints" / "ckpt-00000008.pt")["step"] == 8


def test_nan_loss_stops_naming_the_step_and_keeps_last_good_checkpoint(tmp_path):
    calls = {"n": 0}

    def explodes(model, batch, g):
        calls["n"] += 1
        out = fm_objective(model, batch, g)
        if calls["n"] == 7:
            out.loss = out.loss * float("inf")
        return out

    trainer = Trainer(
        tiny_model(), explodes, tiny_data(), cfg(checkpoint_every=5), coupler=IdentityCoupler(), run_dir=tmp_path
    )
    with pytest.raises(NonFiniteLossError, match=r"step 7\b.*ckpt-00000005\.pt"):
        trainer.fit()
    files = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    assert files == ["ckpt-00000005.pt"]
    state = load_checkpoint(tmp_path / "checkpoints" / files[0])
    assert state["step"] == 5
    assert all(torch.isfinite(v).all() for v in state["model"].values())
    lines = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in lines] == [1, 2, 3, 4, 5, 6]


def test_checkpoint_from_another_model_or_config_is_refused(tmp_path):
    _train(tmp_path, checkpoint_every=4, max_steps=4)
    other = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Tanh(), torch.nn.Linear(8, 2))
    with pytest.raises(CheckpointMismatchError, match=r"0\.weight.*\[16, 3\].*\[8, 3\]"):
        _train(tmp_path, resume=True, model=other)
    with pytest.raises(CheckpointMismatchError, match=r"lr \(checkpoint 0\.001, now 0\.01\).*seed"):
        _train(tmp_path, resume=True, lr=0.01, seed=3)
    # a longer run is a legal change
    _, result = _train(tmp_path, resume=True, max_steps=6)
    assert result.steps == 6


def test_fresh_fit_refuses_a_folder_with_checkpoints(tmp_path):
    _train(tmp_path, max_steps=2)
    with pytest.raises(ValueError, match="resume=True"):
        _train(tmp_path, max_steps=2)


def test_step_decay_every_10_epochs_in_the_log(tmp_path):
    # 96 items / batch 16 = 6 steps per epoch; 21 epochs
    _train(tmp_path, max_steps=None, epochs=21, lr_schedule="step", lr=0.01)
    for r in map(json.loads, (tmp_path / "metrics.jsonl").read_text().splitlines()):
        epoch = (r["step"] - 1) // 6
        assert r["lr"] == pytest.approx(0.01 * 0.98 ** (epoch // 10)), r


def test_labels_reach_the_coupler_and_the_batch():
    z0 = tiny_data()
    labels = torch.arange(96) % 3
    seen = []

    class Recording(IdentityCoupler):
        def pair(self, z0, z1, y0=None, generator=None):
            seen.append((z0.clone(), y0.clone()))
            return super().pair(z0, z1, y0, generator)

    def objective(model, batch, g):
        assert isinstance(batch, Batch)
        # each row keeps its own label
        rows = [int(((z0 - r).abs().sum(1) == 0).nonzero()[0]) for r in batch.z0]
        assert torch.equal(batch.cond, labels[rows])
        return fm_objective(model, batch, g)

    Trainer(tiny_model(), objective, (z0, labels), cfg(max_steps=3), coupler=Recording()).fit()
    assert len(seen) == 3


def test_without_coupler_items_pass_as_collated_and_scalar_loss_is_accepted():
    x, y = tiny_data(), torch.arange(96)
    got = []

    def regression(model, batch, g):
        xb, yb = batch
        got.append(yb)
        return ((model(torch.cat([xb, torch.zeros(len(xb), 1)], 1)) - xb) ** 2).mean()

    Trainer(tiny_model(), regression, TensorDataset(x, y), cfg(max_steps=12)).fit()
    epoch1 = torch.cat(got[:6])
    assert sorted(epoch1.tolist()) == list(range(96))  # every item once per epoch
    assert not torch.equal(epoch1, torch.cat(got[6:]))  # reshuffled


def test_iterable_of_batches_is_passed_through_and_resumes(tmp_path):
    x = tiny_data()
    seen = []

    def regression(model, batch, g):
        seen.append(batch[0][0, 0].item())
        return ((model(torch.cat([batch[0], torch.zeros(len(batch[0]), 1)], 1)) - batch[0]) ** 2).mean()

    loader = DataLoader(TensorDataset(x), batch_size=16, shuffle=False)
    Trainer(tiny_model(), regression, loader, cfg(max_steps=4, checkpoint_every=2), run_dir=tmp_path).fit()
    first = list(seen)
    seen.clear()
    Trainer(tiny_model(), regression, loader, cfg(max_steps=8, checkpoint_every=2), run_dir=tmp_path).fit(resume=True)
    assert seen[:2] == [x[64, 0].item(), x[80, 0].item()]  # batches 5, 6 of epoch 0, not 1, 2
    assert first[0] == x[0, 0].item()


def test_bad_objective_output_is_type_error():
    with pytest.raises(TypeError, match="LossOutput"):
        Trainer(tiny_model(), lambda m, b, g: 1.0, tiny_data(), cfg(), coupler=IdentityCoupler()).fit()


def test_progress_bar_when_asked_and_quiet_when_not_a_tty(capsys):
    _train(max_steps=6, log_every=2, progress=True)
    err = capsys.readouterr().err
    assert "loss=" in err and "lr=" in err and "6/6" in err
    _train(max_steps=6, log_every=2, progress=None)  # captured stderr is not a terminal
    assert capsys.readouterr().err == ""
