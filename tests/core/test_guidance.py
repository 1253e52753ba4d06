"""Classifier-free guidance, condition dropout and multi-factor conditioning.

References: the guidance formula computed by hand from two separate model calls, brute
force over all permutations for label-aware pairing, binomial bounds for the dropout
rate measured on the batches a real Trainer feeds its objective.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

import flowkit
import flowkit.couplers
import flowkit.drifts
import flowkit.objectives
import flowkit.samplers
from flowkit.guidance import CondDropout, GuidedModel, check_guidance_scale, drop_condition
from flowkit.train import TrainConfig, Trainer


def _net(name: str, num_classes, seed: int = 0):
    torch.manual_seed(seed)
    if name == "mlp":
        return flowkit.drifts.build("mlp", dim=6, hidden=32, depth=2, num_classes=num_classes)
    net = flowkit.drifts.build("transformer", dim=3, seq_len=2, width=16, depth=1, heads=2, num_classes=num_classes)
    for p in net.parameters():  # leave the zero initialisation so outputs depend on cond
        torch.nn.init.normal_(p, std=0.2)
    return net


def _z(name: str, n: int, g: torch.Generator) -> torch.Tensor:
    return torch.randn((n, 6) if name == "mlp" else (n, 2, 3), generator=g)


@pytest.mark.parametrize("name", ["mlp", "transformer"])
@pytest.mark.parametrize("num_classes", [4, (4, 3)])
def test_guidance_one_is_bitwise_the_unguided_sampler(name, num_classes):
    net = _net(name, num_classes).eval()
    g = torch.Generator().manual_seed(1)
    z1 = _z(name, 12, g)
    cond = (
        torch.stack([torch.arange(12) % 4, torch.arange(12) % 3], dim=1)
        if isinstance(num_classes, tuple)
        else torch.arange(12) % 4
    )
    for sampler in (flowkit.samplers.build("euler", steps=4), flowkit.samplers.build("divsde", steps=4, eta=0.3)):
        with torch.no_grad():
            plain = sampler.sample(net, z1, cond=cond, generator=torch.Generator().manual_seed(5))
            guided = sampler.sample(
                GuidedModel(net, 1.0, num_classes), z1, cond=cond, generator=torch.Generator().manual_seed(5)
            )
        assert torch.equal(plain, guided)


@pytest.mark.parametrize("name", ["mlp", "transformer"])
@pytest.mark.parametrize("num_classes", [4, (4, 3)])
@pytest.mark.parametrize("w", [0.0, 2.5])
def test_guided_output_is_the_formula_from_two_model_calls(name, num_classes, w):
    net = _net(name, num_classes).eval()
    g = torch.Generator().manual_seed(2)
    z, t = _z(name, 9, g), torch.rand(9, generator=g)
    cond = (
        torch.stack([torch.arange(9) % 4, torch.arange(9) % 3], 1)
        if isinstance(num_classes, tuple)
        else torch.arange(9) % 4
    )
    with torch.no_grad():
        v_cond, v_null = net(z, t, cond), net(z, t, None)
        by_hand = v_null + w * (v_cond - v_null)
        two_calls = GuidedModel(net, w)(z, t, cond)  # no num_classes: two calls, the second with None
        batched = GuidedModel(net, w, num_classes)(z, t, cond)  # one forward over [cond; null]
    assert torch.equal(two_calls, by_hand)
    assert torch.allclose(batched, by_hand, atol=1e-6, rtol=1e-5)
    assert not torch.allclose(by_hand, v_cond, atol=1e-4) or w == 1.0  # the test can fail: w matters


def test_guided_score_for_a_score_sampler():
    """A score network under guidance: the VP sampler sees s_null + w (s_cond - s_null)."""
    net = _net("mlp", 3).eval()
    seen = []

    def score(z, t, cond=None):
        out = net(z, t, cond)
        seen.append((cond, out))
        return out

    z1 = torch.randn(5, 6, generator=torch.Generator().manual_seed(0))
    cond = torch.tensor([0, 1, 2, 0, 1])
    with torch.no_grad():
        flowkit.samplers.build("vp_sde", steps=3).sample(
            GuidedModel(score, 3.0), z1, cond=cond, generator=torch.Generator().manual_seed(0)
        )
    assert len(seen) == 6 and [c is None for c, _ in seen] == [False, True] * 3
    with torch.no_grad():
        g = GuidedModel(score, 3.0)
        z, t = torch.randn(5, 6), torch.full((5,), 0.5)
        assert torch.equal(g(z, t, cond), net(z, t, None) + 3.0 * (net(z, t, cond) - net(z, t, None)))


def test_null_condition_and_multi_factor_embedding():
    net = _net("mlp", (4, 3)).eval()
    z, t = torch.randn(5, 6), torch.rand(5)
    with torch.no_grad():
        assert torch.equal(net(z, t, None), net(z, t, torch.tensor([[4, 3]] * 5)))
        # each factor has its own null: dropping only the style differs from dropping both
        only_style = net(z, t, torch.tensor([[1, 3]] * 5))
        assert not torch.allclose(only_style, net(z, t, None))
        assert not torch.allclose(only_style, net(z, t, torch.tensor([[1, 0]] * 5)))
    with pytest.raises(ValueError, match=r"cond must have shape \(5, 2\)"):
        net(z, t, torch.zeros(5, dtype=torch.long))
    with pytest.raises(ValueError, match=r"cond column k must lie in \[0, num_classes\[k\]\]"):
        net(z, t, torch.tensor([[0, 4]] * 5))
    with pytest.raises(ValueError, match="num_classes"):
        flowkit.drifts.build("mlp", dim=2, num_classes=(3, 0))


def test_an_int_num_classes_keeps_the_checkpoint_layout():
    """Runs written before several factors existed load unchanged (same parameter names)."""
    keys = set(_net("mlp", 4).state_dict())
    assert "embed.classes.table.weight" in keys and not any("tables" in k for k in keys)
    multi = set(_net("mlp", (4, 3)).state_dict())
    assert {"embed.classes.tables.0.weight", "embed.classes.tables.1.weight"} <= multi


@pytest.mark.parametrize("bad", [math.nan, math.inf, -0.5, True, "2"])
def test_guidance_scale_must_be_finite_and_non_negative(bad):
    with pytest.raises(ValueError, match="guidance must be a finite number >= 0"):
        check_guidance_scale(bad)
    with pytest.raises(ValueError, match="guidance"):
        GuidedModel(_net("mlp", 3), bad)


def test_drop_condition_rows_and_factors():
    cond = torch.tensor([[1, 2]] * 4000)
    dropped = drop_condition(cond, 0.25, (5, 6), torch.Generator().manual_seed(0))
    assert set(map(tuple, dropped.unique(dim=0).tolist())) == {(1, 2), (5, 2), (1, 6), (5, 6)}
    assert drop_condition(cond, 0.0, (5, 6)) is cond
    with pytest.raises(ValueError, match="cond_dropout must be a probability"):
        CondDropout(lambda m, b, g: 0, 1.0, 3)
    with pytest.raises(ValueError, match="unconditional"):
        CondDropout(lambda m, b, g: 0, 0.1, None)


@pytest.fixture(scope="module")
def real_labels(shared_data):
    """Root trajectories of real Bandai-Namco-2 clips with their (action, style) rows."""
    from flowkit_motion.data import load_dataset

    clips = load_dataset("bandai-namco-2", split="train")
    x, y = clips.windows(8)
    z0 = torch.as_tensor(x[:, :, 0, :].reshape(len(x), -1))  # root trajectories of real clips
    return z0, torch.stack([torch.as_tensor(y), torch.as_tensor(clips.styles)], dim=1), clips


def test_dropout_rate_measured_on_the_trainer_batch_stream(real_labels):
    """The Trainer's objective sees each factor dropped at rate p, reproducibly per seed."""
    z0, cond, clips = real_labels
    num_classes = (len(clips.label_names), len(clips.style_names))
    p = 0.2

    def run(seed: int) -> list[torch.Tensor]:
        seen: list[torch.Tensor] = []

        def recorder(model, batch, generator):
            seen.append(batch.cond.clone())
            return flowkit.objectives.build("derode")(model, batch, generator)

        net = flowkit.drifts.build("mlp", dim=z0.shape[1], hidden=16, depth=1, num_classes=num_classes)
        cfg = TrainConfig(max_steps=40, batch_size=128, device="cpu", progress=False, seed=seed)
        Trainer(
            net,
            CondDropout(recorder, p, num_classes),
            (z0.float(), cond),
            cfg,
            coupler=flowkit.couplers.build("random"),
        ).fit()
        return seen

    seen = run(0)
    stacked = torch.cat(seen)
    null = torch.tensor(num_classes)
    n = stacked.shape[0]
    for k in range(2):
        rate = float((stacked[:, k] == null[k]).double().mean())
        assert abs(rate - p) < 4 * math.sqrt(p * (1 - p) / n), (k, rate)  # 4 sigma binomial bound
    both = float(((stacked == null).all(1)).double().mean())
    assert abs(both - p * p) < 4 * math.sqrt(p * p * (1 - p * p) / n)
    again = run(0)
    assert all(torch.equal(a, b) for a, b in zip(seen, again))  # the seeded generator: same drops
    assert not all(torch.equal(a, b) for a, b in zip(seen, run(1)))
    # rows that were not dropped keep a real (action, style) pair of the data
    kept = stacked[(stacked != null).all(1)]
    real = set(map(tuple, cond.tolist()))
    assert set(map(tuple, kept.tolist())) <= real


def test_condition_dropout_resumes_bitwise(real_labels, tmp_path):
    """Stopped after 6 steps and resumed to 12: the same drops and the same weights as 12 in one go."""
    z0, cond, clips = real_labels
    num_classes = (len(clips.label_names), len(clips.style_names))

    def train(run_dir, max_steps, resume=False):
        seen: list[torch.Tensor] = []

        def recorder(model, batch, generator):
            seen.append(batch.cond.clone())
            return flowkit.objectives.build("derode")(model, batch, generator)

        torch.manual_seed(0)
        net = flowkit.drifts.build("mlp", dim=z0.shape[1], hidden=16, depth=1, num_classes=num_classes)
        cfg = TrainConfig(max_steps=max_steps, batch_size=64, device="cpu", progress=False, seed=3, checkpoint_every=3)
        trainer = Trainer(
            net,
            CondDropout(recorder, 0.3, num_classes),
            (z0.float(), cond),
            cfg,
            coupler=flowkit.couplers.build("exact_ot"),
            run_dir=run_dir,
        )
        trainer.fit(resume=resume)
        return trainer, seen

    whole, seen_whole = train(tmp_path / "whole", 12)
    train(tmp_path / "split", 6)
    resumed, seen_resumed = train(tmp_path / "split", 12, resume=True)
    assert len(seen_resumed) == 6
    assert all(torch.equal(a, b) for a, b in zip(seen_whole[6:], seen_resumed))
    for a, b in zip(whole.model.state_dict().values(), resumed.model.state_dict().values()):
        assert torch.equal(a, b)


@pytest.mark.parametrize("name", ["random", "exact_ot", "ctransform_ot"])
def test_multi_column_pairing_only_within_equal_label_rows(name):
    """Against brute force: each (action, style) group is matched optimally, never across groups."""
    g = torch.Generator().manual_seed(3)
    y0 = torch.tensor([[0, 0], [0, 1], [1, 0], [0, 0], [0, 1], [1, 0], [0, 0], [1, 1], [0, 1], [0, 0], [1, 0]])
    z0 = torch.randn(len(y0), 2, generator=g)
    z1 = torch.randn(len(y0), 2, generator=g)
    a, b, y = flowkit.couplers.build(name).pair(z0, z1, y0=y0, generator=torch.Generator().manual_seed(0))
    assert torch.equal(a, z0) and torch.equal(y, y0)
    # which noise row went where
    perm = [int(((z1 - b[i]).abs().sum(1) == 0).nonzero()[0]) for i in range(len(y0))]
    assert sorted(perm) == list(range(len(y0)))
    groups: dict[tuple, list[int]] = {}
    for i, row in enumerate(map(tuple, y0.tolist())):
        groups.setdefault(row, []).append(i)
    for members in groups.values():
        cols = sorted(perm[i] for i in members)
        c = ((z0[members, None, :].double() - z1[None, cols, :].double()) ** 2).sum(-1).numpy()
        best = min(c[np.arange(len(members)), list(p)].sum() for p in itertools.permutations(range(len(members))))
        got = sum(float(((z0[i].double() - z1[perm[i]].double()) ** 2).sum()) for i in members)
        assert got >= best - 1e-9
        if name == "exact_ot":  # optimal within the group's own noise rows
            assert got == pytest.approx(best, rel=1e-9)
    # a one-column label row is the same grouping as a 1-D label
    one_col = flowkit.couplers.build(name).pair(z0, z1, y0=y0[:, :1], generator=torch.Generator().manual_seed(0))
    flat = flowkit.couplers.build(name).pair(z0, z1, y0=y0[:, 0], generator=torch.Generator().manual_seed(0))
    assert torch.equal(one_col[1], flat[1])
