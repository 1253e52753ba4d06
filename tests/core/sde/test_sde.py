"""SDE definitions against independent references: moment ODEs, Monte Carlo simulation of
the forward SDE, telescoping sums of the discretisations, and brute-force distances."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial.distance import pdist

from flowkit.sde import VESDE, VPSDE, DivSDE, noise_to_score, suggest_sigma_max


def _moments(sde, t: float, dtype=torch.float64) -> tuple[float, float]:
    """(mean coefficient, variance) of p_t(z | z0) from marginal_prob, for scalar z0 = 1."""
    tt = torch.tensor([t], dtype=dtype)
    mean, std = sde.marginal_prob(torch.ones(1, 1, dtype=dtype), tt)
    return float(mean), float(std) ** 2


def _coeffs(sde, t: float) -> tuple[float, float]:
    """(linear drift coefficient f(z, t) / z, g(t)^2)."""
    tt = torch.tensor([t], dtype=torch.float64)
    drift, diff = sde.sde(torch.ones(1, 1, dtype=torch.float64), tt)
    return float(drift), float(diff) ** 2


@pytest.mark.parametrize(
    "sde", [VPSDE(), VESDE(sigma_min=0.01, sigma_max=50.0), DivSDE(eta=0.3)], ids=["vp", "ve", "div"]
)
@pytest.mark.parametrize("t", [0.1, 0.4, 0.7, 0.9])
def test_marginal_solves_moment_odes(sde, t):
    # For a linear SDE dz = a(t) z dt + g dw: dm/dt = a m and dv/dt = 2 a v + g^2.
    h = 1e-6
    (m_p, v_p), (m_m, v_m) = _moments(sde, t + h), _moments(sde, t - h)
    m, v = _moments(sde, t)
    a, g2 = _coeffs(sde, t)
    dm, dv = (m_p - m_m) / (2 * h), (v_p - v_m) / (2 * h)
    assert dm == pytest.approx(a * m, rel=1e-5, abs=1e-8)
    # VE's std at t = 0 is sigma_min (data taken as pre-perturbed): the ODE still holds.
    assert dv == pytest.approx(2 * a * v + g2, rel=1e-5, abs=1e-6)


@pytest.mark.parametrize(
    "sde,t_end",
    [(VPSDE(), 0.5), (VESDE(sigma_min=0.01, sigma_max=5.0), 0.6), (DivSDE(eta=0.5), 0.6)],
    ids=["vp", "ve", "div"],
)
def test_marginal_matches_simulated_forward_sde(sde, t_end):
    # Independent reference: Euler-Maruyama simulation of the forward SDE from z0 = 1.5.
    gen = torch.Generator().manual_seed(0)
    n, steps = 5000, 250
    z0 = torch.full((n, 1), 1.5, dtype=torch.float64)
    if isinstance(sde, VESDE):  # VE's marginal has std sigma_min at t = 0
        z = z0 + sde.sigma_min * torch.randn(n, 1, generator=gen, dtype=torch.float64)
    else:
        z = z0.clone()
    h = t_end / steps
    for k in range(steps):
        t = torch.full((n,), k * h, dtype=torch.float64)
        drift, diff = sde.sde(z, t)
        z = z + h * drift + diff[:, None] * math.sqrt(h) * torch.randn(n, 1, generator=gen, dtype=torch.float64)
    mean, std = sde.marginal_prob(z0[:1], torch.tensor([t_end], dtype=torch.float64))
    se = float(std) / math.sqrt(n)
    assert float(z.mean()) == pytest.approx(float(mean), abs=5 * se + 2e-3)
    assert float(z.std()) == pytest.approx(float(std), rel=0.05)


def test_vp_reverse_probability_flow_transports_gaussian_marginal():
    # Data N(m, s^2): p_t = N(alpha m, alpha^2 s^2 + std^2). The PF-ODE drift with the exact
    # score must move the mean as d(mean)/dt and scale deviations by d log(sd)/dt.
    sde, m, s = VPSDE(), 0.8, 0.3

    def gaussian(t):
        alpha, var = _moments(sde, t)
        return alpha * m, alpha**2 * s**2 + var

    def score(z, t):
        out = torch.empty_like(z)
        for i, ti in enumerate(t.tolist()):
            mu, var = gaussian(ti)
            out[i] = -(z[i] - mu) / var
        return out

    rsde = sde.reverse(score, probability_flow=True)
    t, h = 0.4, 1e-6
    mu, var = gaussian(t)
    z = torch.tensor([[mu], [mu + 1.0]], dtype=torch.float64)
    drift, diffusion = rsde.sde(z, torch.full((2,), t, dtype=torch.float64))
    dmu = (gaussian(t + h)[0] - gaussian(t - h)[0]) / (2 * h)
    dlogsd = (math.log(gaussian(t + h)[1]) - math.log(gaussian(t - h)[1])) / (4 * h)
    assert float(drift[0]) == pytest.approx(dmu, rel=1e-5)
    assert float(drift[1] - drift[0]) == pytest.approx(dlogsd, rel=1e-5)
    assert torch.equal(diffusion, torch.zeros(2, dtype=torch.float64))
    # the reverse SDE (not PF) keeps the diffusion and doubles the score term
    d_sde, g_sde = sde.reverse(score).sde(z, torch.full((2,), t, dtype=torch.float64))
    f, g = sde.sde(z, torch.full((2,), t, dtype=torch.float64))
    assert torch.allclose(d_sde - f, 2 * (drift - f))
    assert torch.allclose(g_sde, g)


def test_discretizations_telescope():
    # VE (SMLD): the step variances sum to sigma_max^2 over the N discrete times.
    ve = VESDE(sigma_min=0.01, sigma_max=7.0, N=50)
    z = torch.zeros(50, 1, dtype=torch.float64)
    t = torch.arange(50, dtype=torch.float64) / 49
    f, G = ve.discretize(z, t)
    assert torch.equal(f, torch.zeros_like(z))
    assert float((G**2).sum()) == pytest.approx(7.0**2, rel=1e-9)
    # VP (DDPM): z_{i+1} = sqrt(1 - beta_i) z_i + sqrt(beta_i) xi with beta_i = beta(t_i)/N.
    vp = VPSDE(N=40)
    z = torch.ones(40, 1, dtype=torch.float64)
    t = torch.arange(40, dtype=torch.float64) / 39
    f, G = vp.discretize(z, t)
    betas = np.linspace(0.1 / 40, 20.0 / 40, 40)
    np.testing.assert_allclose((f + z).numpy().ravel(), np.sqrt(1 - betas), rtol=1e-12)
    np.testing.assert_allclose(G.numpy(), np.sqrt(betas), rtol=1e-12)
    # reverse discretize of the DDPM step with the PF flag removes the noise
    rev_f, rev_G = vp.reverse(lambda z, t: -z, probability_flow=True).discretize(z, t)
    np.testing.assert_allclose(rev_f.numpy().ravel(), (f + 0.5 * G[:, None] ** 2 * z).numpy().ravel())
    assert torch.equal(rev_G, torch.zeros_like(G))


def test_prior_sampling_and_logp():
    ve = VESDE(sigma_max=3.0)
    a = ve.prior_sampling((20000, 2), generator=torch.Generator().manual_seed(1))
    b = ve.prior_sampling((20000, 2), generator=torch.Generator().manual_seed(1))
    assert torch.equal(a, b) and a.shape == (20000, 2)
    assert float(a.std()) == pytest.approx(3.0, rel=0.02)
    assert VPSDE().prior_sampling((3, 4), dtype=torch.float64).dtype == torch.float64
    z = torch.randn(5, 3)
    ref = torch.distributions.Normal(0.0, 3.0).log_prob(z).sum(1)
    assert torch.allclose(ve.prior_logp(z), ref, atol=1e-5)
    assert torch.allclose(ve.prior_from_noise(z), 3.0 * z)


@pytest.mark.parametrize("sde", [VPSDE(), VESDE()], ids=["vp", "ve"])
def test_noise_to_score_gives_exact_conditional_score(sde):
    z0 = torch.randn(6, 4, dtype=torch.float64)
    t = torch.linspace(0.05, 1.0, 6, dtype=torch.float64)
    mean, std = sde.marginal_prob(z0, t)
    z = mean + std[:, None] * torch.randn(6, 4, dtype=torch.float64)
    eps_net = lambda zz, tt, cond=None: (zz - mean) / std[:, None]  # exact noise of this z0
    score = noise_to_score(eps_net, sde)(z, t)
    assert torch.allclose(score, -(z - mean) / std[:, None] ** 2)


class _EpsNet(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(4, 4)

    def forward(self, z, t, cond=None):
        return self.lin(z)


def test_noise_to_score_trains_the_wrapped_parameters():
    net = _EpsNet()
    wrapped = noise_to_score(net, VPSDE())
    assert {id(p) for p in wrapped.parameters()} == {id(p) for p in net.parameters()}
    wrapped(torch.randn(3, 4), torch.full((3,), 0.5)).sum().backward()
    assert net.lin.weight.grad is not None and float(net.lin.weight.grad.abs().sum()) > 0
    with pytest.raises(TypeError, match="sde"):
        noise_to_score(net, "vp")


def test_divsde_conditional_score():
    sde = DivSDE(eta=0.2)
    z0, z = torch.randn(3, 2), torch.randn(3, 2)
    t = torch.tensor([0.2, 0.5, 0.8])
    mean, std = sde.marginal_prob(z0, t)
    ref = -(z - mean) / std[:, None] ** 2
    assert torch.allclose(sde.conditional_score(z, t, z0), ref, rtol=1e-5)
    with pytest.raises(ValueError, match="eta"):
        DivSDE(eta=0.0).conditional_score(z, t, z0)


def test_suggest_sigma_max_is_largest_pairwise_distance():
    x = torch.randn(300, 3, 4, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    ref = pdist(x.reshape(300, -1).numpy()).max()
    assert suggest_sigma_max(x, chunk=64) == pytest.approx(ref, rel=1e-12)
    with pytest.raises(ValueError, match="z0"):
        suggest_sigma_max(torch.ones(5, 2))
    with pytest.raises(ValueError, match="z0"):
        suggest_sigma_max(torch.ones(1, 2))


@pytest.mark.parametrize(
    "make,arg",
    [
        (lambda: VPSDE(beta_min=-1.0), "beta_min"),
        (lambda: VPSDE(beta_min=5.0, beta_max=1.0), "beta_max"),
        (lambda: VESDE(sigma_min=0.0), "sigma_min"),
        (lambda: VESDE(sigma_min=2.0, sigma_max=1.0), "sigma_max"),
        (lambda: DivSDE(eta=-0.1), "eta"),
        (lambda: DivSDE(eta=float("nan")), "eta"),
        (lambda: VPSDE(N=0), "N"),
        (lambda: VPSDE(beta_max=20.0, N=20), "N"),
    ],
)
def test_bad_parameters_name_the_argument(make, arg):
    with pytest.raises(ValueError, match=arg):
        make()


def test_times_must_be_per_sample():
    sde = VPSDE()
    with pytest.raises(ValueError, match="t must be a tensor of shape"):
        sde.marginal_prob(torch.zeros(4, 2), torch.tensor(0.5))
    with pytest.raises(ValueError, match="t must be a tensor of shape"):
        sde.sde(torch.zeros(4, 2), torch.zeros(3))
