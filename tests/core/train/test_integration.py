"""The trainer with the project's real parts: exact_ot coupler, mlp drift, DerODE objective."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers import cfg
from scipy.optimize import linear_sum_assignment

import flowkit
from flowkit.train import Trainer

objectives = pytest.importorskip("flowkit.objectives")


def _blobs(n: int = 256):
    g = torch.Generator().manual_seed(0)
    labels = torch.arange(n) % 2
    centers = torch.tensor([[3.0, 0.0], [-3.0, 0.0]])
    return centers[labels] + 0.3 * torch.randn(n, 2, generator=g), labels


def test_exact_ot_batches_are_optimal_within_labels_and_derode_learns():
    x, labels = _blobs()
    derode = objectives.build("derode")
    checked = {"n": 0}

    def checking(model, batch, g):
        # an independent optimum: scipy on the full squared-distance matrix, per label
        for c in (0, 1):
            rows = batch.cond == c
            a, b = batch.z0[rows].double(), batch.z1[rows].double()
            cost = torch.cdist(a, b) ** 2
            r, col = linear_sum_assignment(cost.numpy())
            assert float(cost.diagonal().sum()) == pytest.approx(float(cost.numpy()[r, col].sum()), rel=1e-9)
        checked["n"] += 1
        return derode(model, batch, g)

    torch.manual_seed(0)
    net = flowkit.drifts.build("mlp", dim=2, hidden=32, depth=2, num_classes=2)
    config = cfg(max_steps=60, batch_size=64, lr=1e-2, log_every=10, prefetch_coupling=True, coupling_workers=1)
    trainer = Trainer(net, checking, (x, labels), config, coupler=flowkit.couplers.build("exact_ot"))
    result = trainer.fit()
    assert checked["n"] == 60
    # one Euler step of the EMA drift moves class-1 noise towards the class-1 blob
    z1 = torch.randn(512, 2, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        y = torch.ones(512, dtype=torch.long)
        z0_hat = z1 - trainer.ema_model(z1, torch.ones(512), y)
    assert float(z0_hat[:, 0].mean()) < -2.0, z0_hat.mean(0)
    assert np.isfinite(result.final_loss)


def test_exact_ot_warm_start_lost_on_resume_still_gives_the_same_training(tmp_path):
    from helpers import fm_objective, same_weights, tiny_model

    from flowkit.bench.toy2d import draw

    # batches of 256 clustered 2-D points: exact_ot's scipy solver warm-starts from the first
    # batch it sees (the auction, the default where numba is installed, keeps no state)
    x = draw("normal-to-8gaussians", 2048, torch.Generator().manual_seed(3))[0]  # the 8 clusters
    straight = Trainer(
        tiny_model(),
        fm_objective,
        x,
        cfg(max_steps=6, batch_size=256, checkpoint_every=3),
        coupler=flowkit.couplers.build("exact_ot", solver="scipy"),
        run_dir=tmp_path / "straight",
    )
    straight.fit()
    Trainer(
        tiny_model(),
        fm_objective,
        x,
        cfg(max_steps=3, batch_size=256, checkpoint_every=3),
        coupler=flowkit.couplers.build("exact_ot", solver="scipy"),
        run_dir=tmp_path / "resumed",
    ).fit()
    # a new process after a kill: the coupler starts without a reference again
    fresh = flowkit.couplers.build("exact_ot", solver="scipy")
    resumed = Trainer(
        tiny_model(),
        fm_objective,
        x,
        cfg(max_steps=6, batch_size=256, checkpoint_every=3),
        coupler=fresh,
        run_dir=tmp_path / "resumed",
    )
    resumed.fit(resume=True)
    assert len(fresh._references) == 1 and next(iter(fresh._references.values())).cold_wins == 0  # it warm-started
    assert same_weights(resumed.model, straight.model)
