"""The contract every registered sampler keeps, built-ins and installed plug-ins alike.

The tests loop over ``flowkit.samplers.names()``, so a plug-in gets them by being
installed. Each sampler is built with its defaults where it has a ``steps`` option set
small (so the suite stays fast); one that cannot be built without options is skipped
with the reason.
"""

from __future__ import annotations

import inspect

import pytest
import torch

import flowkit
from flowkit.options import spec_from
from flowkit.samplers import Sampler

NAMES = flowkit.samplers.names()
KEYS = {"i", "t", "t_next", "z", "denoised"}


def build(name: str) -> Sampler:
    spec = spec_from(flowkit.samplers.get(name))
    if spec.required:
        pytest.skip(f"sampler {name!r} needs options {sorted(spec.required)} to be built")
    return flowkit.samplers.build(name, **({"steps": 6} if "steps" in spec.annotations else {}))


def model(z, t, cond=None):
    assert t.shape == (z.shape[0],) and t.dtype == z.dtype
    assert float(t.min()) >= 0.0 and float(t.max()) <= 1.0
    return 0.5 * torch.tanh(z) - t[:, None] * z + (0.0 if cond is None else 0.3 * cond.to(z)[:, None])


def z1(n=8, d=3, seed=0, dtype=torch.float32):
    return torch.randn(n, d, generator=torch.Generator().manual_seed(seed), dtype=dtype)


def gen(seed=5):
    return torch.Generator().manual_seed(seed)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_shape_dtype_nfe_and_reproducibility(name, dtype):
    sampler = build(name)
    x = z1(dtype=dtype)
    out = sampler.sample(model, x, generator=gen())
    assert out.shape == x.shape and out.dtype == dtype and torch.isfinite(out).all()
    nfe = sampler.nfe
    res = sampler.run(model, x, generator=gen())
    assert nfe > 0 and res.nfe == nfe == sampler.nfe and res.trajectory is None and res.times is None
    assert torch.equal(res.samples, out)  # one generator seed, one result
    assert not torch.equal(x, out)


@pytest.mark.parametrize("name", NAMES)
def test_record_keeps_the_samples_and_a_decreasing_time_grid(name):
    sampler = build(name)
    plain = sampler.sample(model, z1(), generator=gen())
    res = sampler.run(model, z1(), generator=gen(), record=True)
    traj, times = res.trajectory, res.times
    assert traj.shape[1:] == z1().shape and traj.shape[0] == times.shape[0] >= 2
    assert float(times[0]) == 1.0 and bool((times[1:] < times[:-1]).all()) and float(times[-1]) >= 0.0
    assert torch.equal(traj[-1], res.samples)
    if name != "adaptive":  # adaptive's record grid changes its output times, not its results (tolerance)
        assert torch.equal(res.samples, plain)


@pytest.mark.parametrize("name", NAMES)
def test_callback_reports_every_step_and_changes_nothing(name):
    sampler = build(name)
    seen = []
    plain = sampler.run(model, z1(), generator=gen(), record=True)
    out = sampler.sample(model, z1(), generator=gen(), callback=seen.append, progress=True)
    assert torch.equal(out, plain.samples)
    assert seen and all(set(s) == KEYS for s in seen)
    assert [s["i"] for s in seen] == list(range(len(seen)))
    for s in seen:
        assert s["z"].shape == out.shape and (s["denoised"] is None or s["denoised"].shape == out.shape)
    if name == "adaptive":  # reports model evaluations (documented)
        assert len(seen) == sampler.nfe and all(s["t_next"] is None for s in seen)
    else:  # reports grid steps: t and t_next follow the recorded times, the last z is the output
        times = plain.times.tolist()
        assert [s["t"] for s in seen] == pytest.approx(times[:-1]) and [s["t_next"] for s in seen] == pytest.approx(
            times[1:]
        )
        assert torch.equal(seen[-1]["z"], out)
        assert torch.equal(torch.stack([s["z"] for s in seen]), plain.trajectory[1:])


@pytest.mark.parametrize("name", NAMES)
def test_cond_is_passed_and_checked(name):
    sampler = build(name)
    x = z1(6, 2)
    cond = torch.arange(6)
    with_cond = sampler.sample(model, x, cond=cond, generator=gen())
    without = sampler.sample(model, x, generator=gen())
    assert not torch.allclose(with_cond, without)
    with pytest.raises(ValueError, match="cond"):
        sampler.sample(model, x, cond=torch.arange(5))
    bad = x.clone()
    bad[2, 1] = float("nan")
    with pytest.raises(ValueError, match="z1"):
        sampler.sample(model, bad)
    with pytest.raises(TypeError, match="callback must be callable"):
        sampler.sample(model, x, callback=3)


@pytest.mark.parametrize("name", NAMES)
def test_declares_what_it_integrates(name):
    from flowkit.fit import requirement

    kind, sde_type = requirement(name)
    assert kind in ("drift", "score")
    if kind == "score":
        assert "sde" in inspect.signature(flowkit.samplers.get(name)).parameters
