"""Objectives against hand computations (numpy), exact fields and closed-form minima."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.integrate import quad

import flowkit.objectives as objectives
from flowkit.objectives import DenoisingScoreMatching, DerODELoss
from flowkit.sde import VESDE, VPSDE, noise_to_score
from flowkit.types import Batch, LossOutput


class Linear(torch.nn.Module):
    """v(z, t) = z W^T + t b (tiny model with a closed-form loss and gradient)."""

    def __init__(self, d: int, seed: int = 0) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.W = torch.nn.Parameter(torch.randn(d, d, generator=g, dtype=torch.float64))
        self.b = torch.nn.Parameter(torch.randn(d, generator=g, dtype=torch.float64))
        self.calls: list[int] = []

    def forward(self, z, t, cond=None):
        self.calls.append(z.shape[0])
        return z @ self.W.T + t[:, None] * self.b


class FixedTimes:
    """A time sampler returning given times in order (t first, then t')."""

    def __init__(self, *times: torch.Tensor) -> None:
        self.times = list(times)

    def __call__(self, n, generator, device, dtype):
        return self.times.pop(0).to(device=device, dtype=dtype)


def _pair(b=6, d=3, seed=1):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, d, generator=g, dtype=torch.float64), torch.randn(b, d, generator=g, dtype=torch.float64)


def test_registry():
    assert {"derode", "dsm_vp", "dsm_ve"} <= set(objectives.names())
    assert isinstance(objectives.build("derode", lambda_cl=0.0), DerODELoss)
    assert isinstance(objectives.build("dsm_vp").sde, VPSDE)
    ve = objectives.build("dsm_ve", sigma_max=12.0)
    assert isinstance(ve.sde, VESDE) and ve.sde.sigma_max == 12.0
    with pytest.raises(KeyError, match="derode"):
        objectives.build("derod")
    with pytest.raises(TypeError, match="consistency"):
        objectives.build("derode", consistency="neither")


@pytest.mark.parametrize("mode", ["stopgrad", "both"])
def test_derode_loss_and_gradient_match_hand_computation(mode):
    z0, z1 = _pair()
    t = torch.tensor([0.0, 0.1, 0.35, 0.5, 0.9, 1.0], dtype=torch.float64)
    t2 = torch.tensor([0.7, 0.2, 0.35, 0.05, 0.4, 0.6], dtype=torch.float64)
    model = Linear(3)
    lam = 0.3
    out = DerODELoss(lambda_cl=lam, consistency=mode, time_sampler=FixedTimes(t, t2))(model, Batch(z0, z1))
    out.loss.backward()

    W, b = model.W.detach().numpy(), model.b.detach().numpy()
    Z0, Z1, T, T2 = z0.numpy(), z1.numpy(), t.numpy()[:, None], t2.numpy()[:, None]
    zt, zt2 = (1 - T) * Z0 + T * Z1, (1 - T2) * Z0 + T2 * Z1
    v, v2 = zt @ W.T + T * b, zt2 @ W.T + T2 * b
    n = Z0.size  # means over elements
    r, c = v - (Z1 - Z0), v - v2
    drift, cons = (r**2).sum() / n, (c**2).sum() / n
    assert out.metrics["drift"] == pytest.approx(drift, rel=1e-12)
    assert out.metrics["consistency"] == pytest.approx(cons, rel=1e-12)
    assert out.loss.item() == pytest.approx(drift + lam * cons, rel=1e-12)
    assert out.metrics["total"] == pytest.approx(drift + lam * cons, rel=1e-12)
    gW = 2 / n * r.T @ zt
    gb = 2 / n * (r * T).sum(0)
    if mode == "stopgrad":  # d/dv of ||v - sg(v2)||^2 only
        gW += lam * 2 / n * c.T @ zt
        gb += lam * 2 / n * (c * T).sum(0)
    else:
        gW += lam * 2 / n * c.T @ (zt - zt2)
        gb += lam * 2 / n * (c * (T - T2)).sum(0)
    np.testing.assert_allclose(model.W.grad.numpy(), gW, rtol=1e-10)
    np.testing.assert_allclose(model.b.grad.numpy(), gb, rtol=1e-10)


def test_stopgrad_and_both_differ_only_in_the_t_prime_branch():
    z0, z1 = _pair()
    grads, losses = {}, {}
    for mode in ["stopgrad", "both"]:
        model = Linear(3)
        g = torch.Generator().manual_seed(4)
        out = DerODELoss(lambda_cl=0.3, consistency=mode)(model, Batch(z0, z1), generator=g)
        out.loss.backward()
        grads[mode], losses[mode] = model.W.grad.clone(), out.loss.item()
        # stopgrad: one graph forward of B rows + one no-grad forward; both: one of 2B rows
        assert model.calls == ([6, 6] if mode == "stopgrad" else [12])
    assert losses["stopgrad"] == pytest.approx(losses["both"], rel=1e-12)  # same value
    assert not torch.allclose(grads["stopgrad"], grads["both"])  # different gradients


def test_lambda_zero_is_plain_drift_matching_with_one_forward():
    z0, z1 = _pair()
    model = Linear(3)
    t = torch.linspace(0, 1, 6, dtype=torch.float64)
    out = objectives.build("derode", lambda_cl=0.0, time_sampler=FixedTimes(t))(model, Batch(z0, z1))
    assert model.calls == [6]
    zt = (1 - t[:, None]) * z0 + t[:, None] * z1
    with torch.no_grad():
        ref = ((model(zt, t) - (z1 - z0)) ** 2).mean().item()
    assert out.loss.item() == pytest.approx(ref, rel=1e-12)
    assert out.metrics == {"drift": pytest.approx(ref), "consistency": 0.0, "total": pytest.approx(ref)}


def test_exact_velocity_of_two_pair_toy_has_zero_loss():
    # Two pairs on the horizontal lines y = +1 and y = -1: their straight paths never meet,
    # so the exact velocity field is u_A above the x-axis and u_B below it.
    z0 = torch.tensor([[-2.0, 1.0], [3.0, -1.0]])
    z1 = torch.tensor([[4.0, 1.0], [-1.0, -1.0]])
    u = z1 - z0

    def exact(z, t, cond=None):
        return torch.where(z[:, 1:2] > 0, u[0], u[1])

    g = torch.Generator().manual_seed(0)
    out = DerODELoss(lambda_cl=0.3, consistency="both")(exact, Batch(z0.repeat(50, 1), z1.repeat(50, 1)), g)
    assert out.loss.item() == 0.0 and out.metrics["consistency"] == 0.0
    # a field that is right on average but not per pair has positive drift loss
    mean_field = lambda z, t, cond=None: u.mean(0).expand_as(z)
    assert DerODELoss()(mean_field, Batch(z0, z1), g).metrics["drift"] > 1.0


def test_derode_time_samplers_and_reproducibility():
    z0, z1 = _pair(b=64)
    model = Linear(3)
    for ts in ["uniform", "logit_normal"]:
        obj = DerODELoss(time_sampler=ts)
        a = obj(model, Batch(z0, z1), torch.Generator().manual_seed(5))
        b = obj(model, Batch(z0, z1), torch.Generator().manual_seed(5))
        c = obj(model, Batch(z0, z1), torch.Generator().manual_seed(6))
        assert isinstance(a, LossOutput) and a.loss.item() == b.loss.item() != c.loss.item()


def test_derode_handles_sequences_and_cond():
    seen = {}

    def model(z, t, cond=None):
        seen["cond"] = cond
        return torch.zeros_like(z)

    z0, z1 = torch.randn(4, 5, 3), torch.randn(4, 5, 3)
    cond = torch.tensor([0, 1, 2, 1])
    out = DerODELoss(consistency="both")(model, Batch(z0, z1, cond))
    assert torch.equal(seen["cond"], torch.cat([cond, cond]))
    assert out.metrics["drift"] == pytest.approx(float(((z1 - z0) ** 2).mean()), rel=1e-6)


@pytest.mark.parametrize(
    "make_batch,arg",
    [
        (lambda: Batch(torch.randn(4, 2), torch.randn(4, 3)), "batch.z1"),
        (lambda: Batch(torch.randn(4, 2), torch.randn(5, 2)), "batch.z1"),
        (lambda: Batch(torch.full((4, 2), float("nan")), torch.randn(4, 2)), "batch.z0"),
        (lambda: Batch(torch.randn(4, 2), torch.randn(4, 2), torch.arange(3)), "batch.cond"),
        (lambda: Batch(torch.randn(4, 2), None), "batch.z1"),
    ],
)
def test_derode_bad_batches_name_the_argument(make_batch, arg):
    model = lambda z, t, cond=None: z
    with pytest.raises(ValueError, match=arg):
        DerODELoss()(model, make_batch())


def test_derode_bad_options_and_outputs():
    with pytest.raises(ValueError, match="lambda_cl"):
        DerODELoss(lambda_cl=-0.1)
    with pytest.raises(ValueError, match="consistency"):
        DerODELoss(consistency="left")
    with pytest.raises(ValueError, match="time_sampler"):
        DerODELoss(time_sampler="cosine")
    batch = Batch(torch.randn(4, 2), torch.randn(4, 2))
    with pytest.raises(ValueError, match="t must lie"):
        DerODELoss(time_sampler=lambda n, g, d, dt: torch.full((n,), 1.5))(lambda z, t, c=None: z, batch)
    with pytest.raises(ValueError, match="model returned"):
        DerODELoss()(lambda z, t, c=None: z[:, :1], batch)
    with pytest.raises(TypeError, match="batch"):
        DerODELoss()(lambda z, t, c=None: z, (batch.z0, batch.z1))


# -- denoising score matching -----------------------------------------------------------
M, S = 0.7, 0.4  # data N(M, S^2) per element


def exact_gaussian_score(sde):
    def score(z, t, cond=None):
        mean, std = sde.marginal_prob(torch.full_like(z, M), t)
        alpha = mean / M
        var = (alpha * S) ** 2 + std[:, None] ** 2
        return -(z - mean) / var

    return score


def minimal_song_loss(sde, eps):
    """E_t[a^2 S^2 / (a^2 S^2 + std^2)]: the DSM (lambda = std^2) loss of the exact score."""

    def per_t(t):
        mean, std = sde.marginal_prob(torch.ones(1, 1, dtype=torch.float64), torch.tensor([t], dtype=torch.float64))
        a2s2 = float(mean) ** 2 * S**2
        return a2s2 / (a2s2 + float(std) ** 2)

    return quad(per_t, eps, 1.0, limit=200)[0] / (1.0 - eps)


@pytest.mark.parametrize("name", ["dsm_vp", "dsm_ve"])
def test_dsm_exact_score_attains_closed_form_minimum(name):
    obj = objectives.build(name)
    g = torch.Generator().manual_seed(0)
    z0 = M + S * torch.randn(20000, 2, generator=g, dtype=torch.float64)
    exact = exact_gaussian_score(obj.sde)
    out = obj(exact, Batch(z0, None), generator=g)
    assert out.metrics["dsm"] == pytest.approx(minimal_song_loss(obj.sde, obj.eps), rel=0.05)
    # any perturbation of the exact score costs more, on the same draws
    for perturbed in [lambda z, t, c=None: 1.2 * exact(z, t), lambda z, t, c=None: exact(z, t) + 0.3]:
        g2 = torch.Generator().manual_seed(1)
        worse = obj(perturbed, Batch(z0, None), generator=g2)
        best = obj(exact, Batch(z0, None), generator=torch.Generator().manual_seed(1))
        assert worse.loss.item() > best.loss.item()


def test_dsm_likelihood_weighting_prefers_exact_score():
    obj = objectives.build("dsm_vp", weighting="likelihood")
    z0 = M + S * torch.randn(4000, 2, dtype=torch.float64)
    exact = exact_gaussian_score(obj.sde)
    best = obj(exact, Batch(z0, None), torch.Generator().manual_seed(2))
    worse = obj(lambda z, t, c=None: 0.9 * exact(z, t), Batch(z0, None), torch.Generator().manual_seed(2))
    assert math.isfinite(best.loss.item()) and worse.loss.item() > best.loss.item()


def test_dsm_hand_computation_uses_batch_noise():
    sde = VPSDE()
    obj = DenoisingScoreMatching(sde, eps=1e-3)
    z0, xi = _pair(b=8, d=2, seed=3)
    model = Linear(2, seed=2)
    out = obj(model, Batch(z0, xi), generator=torch.Generator().manual_seed(9))
    # t ~ U[eps, 1] from the generator (the only draw when the batch carries the noise)
    t = 1e-3 + (1 - 1e-3) * torch.rand(8, generator=torch.Generator().manual_seed(9), dtype=torch.float64)
    T = t.numpy()
    lmc = -0.25 * T**2 * (20.0 - 0.1) - 0.5 * T * 0.1
    alpha, std = np.exp(lmc)[:, None], np.sqrt(1 - np.exp(2 * lmc))[:, None]
    zt = alpha * z0.numpy() + std * xi.numpy()
    W, b = model.W.detach().numpy(), model.b.detach().numpy()
    s = zt @ W.T + T[:, None] * b
    ref = ((s * std + xi.numpy()) ** 2).mean()
    assert out.loss.item() == pytest.approx(ref, rel=1e-10)
    # without batch noise the generator supplies it: reproducible, and different
    a = obj(model, Batch(z0, None), torch.Generator().manual_seed(9))
    b2 = obj(model, Batch(z0, None), torch.Generator().manual_seed(9))
    assert a.loss.item() == b2.loss.item() != out.loss.item()
    assert obj(model, z0, torch.Generator().manual_seed(9)).loss.item() == a.loss.item()  # bare tensor


def test_dsm_song_weighting_of_wrapped_eps_model_is_eps_loss():
    sde = VPSDE()
    eps_net = Linear(2, seed=5)
    z0, xi = _pair(b=8, d=2, seed=6)
    out = DenoisingScoreMatching(sde)(noise_to_score(eps_net, sde), Batch(z0, xi), torch.Generator().manual_seed(1))
    t = 1e-5 + (1 - 1e-5) * torch.rand(8, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    mean, std = sde.marginal_prob(z0, t)
    zt = mean + std[:, None] * xi
    with torch.no_grad():
        ref = ((eps_net(zt, t) - xi) ** 2).mean().item()
    assert out.loss.item() == pytest.approx(ref, rel=1e-9)


def test_dsm_bad_options():
    with pytest.raises(ValueError, match="eps"):
        DenoisingScoreMatching(VPSDE(), eps=0.0)
    with pytest.raises(ValueError, match="weighting"):
        DenoisingScoreMatching(VPSDE(), weighting="uniform")
    with pytest.raises(TypeError, match="sde"):
        DenoisingScoreMatching("vp")
    with pytest.raises(ValueError, match="sigma_max"):
        objectives.build("dsm_ve", sigma_min=1.0, sigma_max=0.5)
