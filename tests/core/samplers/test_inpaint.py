"""Inpainting: every registered sampler fills in the rest of a partly given sample.

The contract part loops over ``flowkit.samplers.names()`` like the sampler contract;
the reference part checks the filled-in coordinate against the closed-form conditional
of the target (a correlated Gaussian, and the 2-D toy's 8 Gaussians) under the exact
velocity of each target's flow.
"""

from __future__ import annotations

import math

import pytest
import torch

import flowkit
from flowkit.bench.data2d import sample_8gaussians
from flowkit.guidance import GuidedModel
from flowkit.options import spec_from
from flowkit.samplers import InpaintingSampler, Known, Sampler

NAMES = flowkit.samplers.names()
M = torch.tensor([1.0, -1.0])  # correlated Gaussian target N(M, C), rho = 0.9
C = torch.tensor([[1.0, 0.9], [0.9, 1.0]])
ANGLES = torch.arange(8) * math.pi / 4
CENTERS = 5.0 * torch.stack([ANGLES.cos(), ANGLES.sin()], 1)  # flowkit.bench.data2d's 8 Gaussians
VAR = 0.1


def base(name: str) -> Sampler:
    spec = spec_from(flowkit.samplers.get(name))
    if spec.required:
        pytest.skip(f"sampler {name!r} needs options {sorted(spec.required)} to be built")
    return flowkit.samplers.build(name, **({"steps": 6} if "steps" in spec.annotations else {}))


def model(z, t, cond=None):
    # coupled coordinates, so the free ones see the given one
    return 0.5 * torch.tanh(z.roll(1, dims=1)) - t[:, None] * z + (0.0 if cond is None else 0.3 * cond.to(z)[:, None])


def gaussian_velocity(z, t, cond=None):
    """Exact E[z1 - x | z_t] on z_t = (1 - t) x + t z1, x ~ N(M, C), z1 ~ N(0, I)."""
    a, tt = (1 - t)[:, None, None], t[:, None, None]
    inv = torch.linalg.inv(a**2 * C.to(z) + tt**2 * torch.eye(2, dtype=z.dtype))
    d = (z - (1 - t)[:, None] * M.to(z))[:, :, None]
    return (tt * inv @ d)[:, :, 0] - M.to(z) - ((a * C.to(z)) @ inv @ d)[:, :, 0]


def mixture_velocity(z, t, cond=None):
    """Exact velocity of N(0, I) -> the 8 Gaussians (each N(c_k, VAR I)), by component posterior."""
    a, tt = (1 - t)[:, None, None], t[:, None, None]
    var = a**2 * VAR + tt**2
    d = z[:, None, :] - a * CENTERS.to(z)[None]
    r = torch.softmax(-(d**2).sum(-1) / (2 * var[..., 0]), 1)[..., None]
    return (r * (tt / var * d - CENTERS.to(z)[None] - a * VAR / var * d)).sum(1)


def given_first(n: int, d: int, value: float) -> Known:
    values = torch.zeros(n, d)
    values[:, 0] = value
    mask = torch.zeros(n, d, dtype=torch.bool)
    mask[:, 0] = True
    return Known(values, mask)


def noise(n=8, d=3, seed=0):
    return torch.randn(n, d, generator=torch.Generator().manual_seed(seed))


def gen(seed=5):
    return torch.Generator().manual_seed(seed)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("mode", ["replace", "guide"])
def test_every_sampler_holds_the_given_part_and_keeps_its_contract(name, mode):
    sampler = InpaintingSampler(base(name), given_first(8, 3, 0.7), mode=mode)
    assert sampler.needs == sampler.base.needs and sampler.sde_type is sampler.base.sde_type
    x = noise()
    out = sampler.sample(model, x, generator=gen())
    assert out.shape == x.shape and torch.isfinite(out).all()
    assert torch.equal(out[:, 0], torch.full((8,), 0.7))  # exactly the given values
    plain = base(name).sample(model, x, generator=gen())
    if name == "divsde":  # its one evaluation is at t = 1, where the path carries nothing of the values
        assert torch.equal(out[:, 1:], plain[:, 1:])
    else:
        assert not torch.allclose(out[:, 1:], plain[:, 1:])  # the rest sees them
    res = sampler.run(model, x, generator=gen(), record=True)
    assert res.nfe == sampler.nfe > 0 and torch.equal(res.trajectory[-1], res.samples)
    if name != "adaptive":  # adaptive's record grid changes its output times, not its results (tolerance)
        assert torch.equal(res.samples, out)
    seen = []
    assert torch.equal(sampler.sample(model, x, generator=gen(), callback=seen.append), out)
    assert seen and (name == "adaptive" or torch.equal(seen[-1]["z"], out))  # adaptive reports evaluations
    with_cond = sampler.sample(model, x, cond=torch.arange(8), generator=gen())
    assert not torch.allclose(with_cond[:, 1:], out[:, 1:])


def test_by_name_with_options_and_bad_input_named():
    known = given_first(4, 2, 1.0)
    sampler = InpaintingSampler("euler", known, steps=3)
    sampler.sample(model, noise(4, 2))
    assert sampler.nfe == 3
    with pytest.raises(ValueError, match="base options"):
        InpaintingSampler(flowkit.samplers.build("euler"), known, steps=3)
    with pytest.raises(ValueError, match="mode"):
        InpaintingSampler("euler", known, mode="paint")
    with pytest.raises(ValueError, match="no value"):
        InpaintingSampler("euler", Known(torch.zeros(4, 2), torch.zeros(4, 2, dtype=torch.bool)))
    with pytest.raises(ValueError, match="finite"):
        InpaintingSampler("euler", Known(torch.full((4, 2), math.nan), torch.ones(4, 2, dtype=torch.bool)))
    with pytest.raises(ValueError, match="known.values have shape"):
        sampler.sample(model, noise(4, 3))
    with pytest.raises(ValueError, match="only be guided"):
        InpaintingSampler(
            "euler", Known(torch.zeros(4, 1), torch.ones(4, 1, dtype=torch.bool), space=lambda z: z), mode="replace"
        )


def test_composes_with_classifier_free_guidance():
    net = flowkit.drifts.build("mlp", dim=2, hidden=16, num_classes=3)
    y = torch.tensor([0, 1, 2, 0])
    outs = [
        InpaintingSampler("euler", given_first(4, 2, -2.0), mode="guide", steps=4).sample(
            GuidedModel(net, scale=w, num_classes=3), noise(4, 2), cond=y
        )
        for w in (1.0, 3.0)
    ]
    assert all(torch.equal(o[:, 0], torch.full((4,), -2.0)) for o in outs)
    assert not torch.allclose(outs[0][:, 1], outs[1][:, 1])


def test_guide_in_another_space_moves_the_sample_towards_it():
    # given: the sum of the two coordinates (a linear map of the sample), Gaussian target
    known = Known(
        torch.full((2000, 1), 2.0), torch.ones(2000, 1, dtype=torch.bool), space=lambda z: z.sum(1, keepdim=True)
    )
    free = flowkit.samplers.build("euler", steps=40).sample(gaussian_velocity, noise(2000, 2))
    held = InpaintingSampler("euler", known, mode="guide", scale=4.0, steps=40).sample(
        gaussian_velocity, noise(2000, 2)
    )
    assert abs(float(free.sum(1).mean())) < 0.15  # the target's sum has mean 0
    assert abs(float(held.sum(1).mean()) - 2.0) < abs(float(free.sum(1).mean()) - 2.0) / 3


@pytest.mark.parametrize("name,opts", [("euler", {"steps": 50}), ("dpmpp_2m", {"steps": 20})])
def test_the_filled_coordinate_follows_the_gaussian_conditional(name, opts):
    # y | x = 2 ~ N(-1 + 0.9 * 3, 1 - 0.81): mean -0.1, std 0.436; replacement alone is
    # biased (the measured reason "guide" is the default, docs/inpainting.md)
    n = 4000
    out = {
        mode: InpaintingSampler(name, given_first(n, 2, 2.0), mode=mode, **opts).sample(gaussian_velocity, noise(n, 2))[
            :, 1
        ]
        for mode in ("replace", "guide")
    }
    assert abs(float(out["guide"].mean()) + 0.1) < 0.1 and abs(float(out["guide"].std()) - 0.436) < 0.08
    assert abs(float(out["replace"].mean()) + 0.1) > 0.3


def test_toy_8gaussians_given_x_fills_y_from_the_conditional_mixture():
    # x = 0: only the components at (0, 5) and (0, -5) carry weight, equally; y | x is
    # their mixture (std sqrt(0.1) about +-5). Reference: the data set's own sampler.
    n = 4000
    y = InpaintingSampler("euler", given_first(n, 2, 0.0), steps=50).sample(mixture_velocity, noise(n, 2))[:, 1]
    ref = sample_8gaussians(400_000, gen(3))
    ref_y = ref[ref[:, 0].abs() < 0.05, 1]
    assert abs(float((y > 0).float().mean()) - float((ref_y > 0).float().mean())) < 0.04
    assert abs(float(y.abs().mean()) - float(ref_y.abs().mean())) < 0.1
    assert abs(float(y.abs().std()) - float(ref_y.abs().std())) < 0.06
    assert float(((y.abs() - 5).abs() > 1).float().mean()) < 0.02
