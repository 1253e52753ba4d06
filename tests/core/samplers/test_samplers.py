"""Built-in samplers against closed forms and independent re-implementations.

References: Euler's exact discrete solution of linear ODEs, analytic ODE solutions for
the adaptive solver, a numpy re-implementation of DSDFM Algorithm 1, the exact velocity
of a Gaussian-to-Gaussian flow and the exact score of Gaussian data under VP / VE.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import flowkit
from flowkit.sde import VESDE, VPSDE, noise_to_score

M = torch.tensor([1.0, -2.0])  # Gaussian data N(M, S^2 I) in 2-D
S = 0.5
ALL = ["euler", "dpmpp_2m", "adaptive", "divsde", "drift_sde", "vp_sde", "ve_sde"]
STOCHASTIC = ["divsde", "drift_sde", "vp_sde", "ve_sde"]


def gaussian_velocity(z: torch.Tensor, t: torch.Tensor, cond=None) -> torch.Tensor:
    """Exact E[z1 - z0 | z_t] on z_t = (1-t) z0 + t z1, z0 ~ N(M, S^2), z1 ~ N(0, I) independent."""
    a = (1 - t)[:, None]
    tt = t[:, None]
    var = a**2 * S**2 + tt**2
    m = M.to(z)
    return -m + (tt - a * S**2) * (z - a * m) / var


def gaussian_score(sde):
    """Exact grad log p_t for data N(M, S^2) under ``sde`` (mean coefficient alpha, std sigma)."""

    def score(z, t, cond=None):
        mean, std = sde.marginal_prob(M.to(z).expand_as(z), t)
        alpha = mean / M.to(z)
        var = (alpha * S) ** 2 + std[:, None] ** 2
        return -(z - mean) / var

    return score


def noise(n=4000, d=2, seed=0, dtype=torch.float32):
    return torch.randn(n, d, generator=torch.Generator().manual_seed(seed), dtype=dtype)


def assert_gaussian(x, mean_tol=0.05, std_tol=0.04):
    np.testing.assert_allclose(x.mean(0).numpy(), M.numpy(), atol=mean_tol)
    np.testing.assert_allclose(x.std(0).numpy(), [S, S], atol=std_tol)


def test_registered_names():
    assert set(ALL) <= set(flowkit.samplers.names())


# -- euler ------------------------------------------------------------------------------
@pytest.mark.parametrize("steps", [1, 3, 17])
def test_euler_linear_ode_matches_discrete_closed_form(steps):
    # v = a z + c t: each step z <- (1 - a h) z - c h t_k with t_k = 1 - k h.
    a, c = 0.7, 2.0
    z1 = noise(5, 3, dtype=torch.float64)
    model = lambda z, t, cond=None: a * z + c * t[:, None]
    sampler = flowkit.samplers.build("euler", steps=steps)
    out = sampler.sample(model, z1)
    h = 1.0 / steps
    ref = z1.numpy().copy()
    for k in range(steps):
        ref = (1 - a * h) * ref - c * h * (1 - k * h)
    np.testing.assert_allclose(out.numpy(), ref, rtol=1e-12)
    assert sampler.nfe == steps


def test_euler_one_step_is_derode_one_step():
    z1 = noise(7, 4)
    model = lambda z, t, cond=None: torch.sin(3 * z) + t[:, None] ** 2
    out = flowkit.samplers.build("euler", steps=1).sample(model, z1)
    assert torch.equal(out, z1 - model(z1, torch.ones(7)))


def test_euler_recovers_gaussian_and_records_trajectory():
    sampler = flowkit.samplers.build("euler", steps=50)
    res = sampler.run(gaussian_velocity, noise(), record=True)
    assert_gaussian(res.samples, mean_tol=0.03, std_tol=0.02)
    assert res.trajectory.shape == (51, 4000, 2) and res.nfe == 50
    assert torch.equal(res.trajectory[-1], res.samples) and torch.equal(res.trajectory[0], noise())
    np.testing.assert_allclose(res.times.numpy(), np.linspace(1, 0, 51), atol=1e-7)


@pytest.mark.parametrize("shift", [0.5, 3.0])
def test_shifted_euler_follows_the_shifted_grid_and_converges(shift):
    # the grid in closed form: t_k = s u / (1 + (s - 1) u), u = 1 - k / steps
    sampler = flowkit.samplers.build("euler", steps=4, shift=shift)
    u = np.linspace(1, 0, 5)
    np.testing.assert_allclose(sampler.grid(), shift * u / (1 + (shift - 1) * u), rtol=0, atol=1e-15)
    # each step is an Euler step over its own interval: v = a z + c t, as above
    a, c = 0.7, 2.0
    model = lambda z, t, cond=None: a * z + c * t[:, None]
    z1 = noise(5, 3, dtype=torch.float64)
    grid = sampler.grid()
    ref = z1.numpy().copy()
    for t, t_next in zip(grid[:-1], grid[1:]):
        ref = ref - (t - t_next) * (a * ref + c * t)
    np.testing.assert_allclose(sampler.sample(model, z1).numpy(), ref, rtol=1e-12)
    # and it is still a consistent integrator: the exact solution of dz/dt = a z + c t
    fine = flowkit.samplers.build("euler", steps=2000, shift=shift).sample(model, z1)
    exact = flowkit.samplers.build("adaptive", rtol=1e-10, atol=1e-10).sample(model, z1)
    np.testing.assert_allclose(fine.numpy(), exact.numpy(), rtol=0, atol=2e-3)  # first order: O(1/steps)


def test_shift_one_is_the_equal_grid_bitwise_and_bad_shifts_name_the_argument():
    from flowkit.samplers import time_grid

    for steps, t_end in [(5, 0.0), (7, 1e-3), (100, 1e-5)]:
        assert time_grid(steps, t_end, shift=1.0) == [1.0 - (1.0 - t_end) * k / steps for k in range(steps)] + [t_end]
    for name in ("euler", "drift_sde"):
        for bad in (0.0, -1.0, float("nan"), float("inf")):
            with pytest.raises(ValueError, match="shift"):
                flowkit.samplers.build(name, steps=5, shift=bad)
    drift = flowkit.samplers.build("drift_sde", steps=6, eta=0.0, shift=2.0)
    assert drift.grid() == time_grid(6, shift=2.0)


# -- dpmpp_2m ---------------------------------------------------------------------------
@pytest.mark.parametrize("shift", [1.0, 3.0])
def test_dpmpp_2m_is_exact_on_straight_paths(shift):
    # a point mass per row: v = (z - z0) / t, so every data estimate z - t v is z0 itself
    target = torch.tensor([[2.0, -1.0], [0.5, 3.0]], dtype=torch.float64)
    model = lambda z, t, cond=None: (z - target) / t[:, None]
    seen = []
    sampler = flowkit.samplers.build("dpmpp_2m", steps=4, shift=shift)
    out = sampler.sample(model, noise(2, 2, dtype=torch.float64), callback=lambda s: seen.append(s["denoised"]))
    np.testing.assert_allclose(out.numpy(), target.numpy(), rtol=0, atol=1e-12)
    assert sampler.nfe == 4 and len(seen) == 4
    for d in seen:  # the callback gets the data estimate z - t v of each step
        np.testing.assert_allclose(d.numpy(), target.numpy(), rtol=0, atol=1e-12)


def test_dpmpp_2m_beats_euler_at_equal_evaluations_on_an_exact_field():
    # the exact Gaussian-to-Gaussian velocity; reference: dopri5 at tight tolerance. The
    # steps next to t = 0 and 1 stay O(1) long in log-SNR whatever the step count, so the
    # error does not fall by a clean 4x per halving; it is 5-10x below Euler's throughout.
    z1 = noise(200, 2, dtype=torch.float64)
    exact = flowkit.samplers.build("adaptive", rtol=1e-11, atol=1e-11).sample(gaussian_velocity, z1)

    def error(name, steps):
        out = flowkit.samplers.build(name, steps=steps).sample(gaussian_velocity, z1)
        return float((out - exact).abs().max())

    dpm = [error("dpmpp_2m", s) for s in (8, 16, 32, 64)]
    euler = [error("euler", s) for s in (8, 16, 32, 64)]
    assert all(d < e / 4 for d, e in zip(dpm, euler)), (dpm, euler)
    assert all(a > b for a, b in zip(dpm, dpm[1:])), dpm
    assert 1.7 < euler[0] / euler[1] < 2.3  # Euler: first order


def test_dpmpp_2m_checks_its_arguments():
    for bad in ({"steps": 0}, {"shift": 0.0}, {"shift": float("nan")}):
        with pytest.raises(ValueError, match="steps|shift"):
            flowkit.samplers.build("dpmpp_2m", **bad)


# -- adaptive ---------------------------------------------------------------------------
def test_adaptive_matches_analytic_solution_and_counts_nfe():
    # dz/dt = cos(t) z  ->  z(t) = z(1) exp(sin t - sin 1)
    calls = []

    def model(z, t, cond=None):
        calls.append(1)
        return torch.cos(t)[:, None] * z

    z1 = noise(6, 3, dtype=torch.float64)
    sampler = flowkit.samplers.build("adaptive", rtol=1e-8, atol=1e-8, record_steps=4)
    res = sampler.run(model, z1, record=True)
    assert res.nfe == sampler.nfe == len(calls) > 0
    times = np.linspace(1, 0, 5)
    np.testing.assert_allclose(res.times.numpy(), times)
    ref = z1.numpy()[None] * np.exp(np.sin(times) - np.sin(1.0))[:, None, None]
    np.testing.assert_allclose(res.trajectory.numpy(), ref, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(res.samples.numpy(), ref[-1], rtol=1e-6, atol=1e-7)


def test_adaptive_tolerance_and_methods():
    model = lambda z, t, cond=None: z  # z(0) = z1 / e
    z1 = noise(4, 2, dtype=torch.float64)
    loose = flowkit.samplers.build("adaptive", rtol=1e-3, atol=1e-3)
    tight = flowkit.samplers.build("adaptive", rtol=1e-9, atol=1e-9)
    err_loose = float((loose.sample(model, z1) - z1 / math.e).abs().max())
    err_tight = float((tight.sample(model, z1) - z1 / math.e).abs().max())
    assert err_tight < 1e-8 and err_tight < err_loose and tight.nfe > loose.nfe
    rk4 = flowkit.samplers.build("adaptive", method="rk4", step_size=0.25)
    np.testing.assert_allclose(rk4.sample(model, z1).numpy(), (z1 / math.e).numpy(), rtol=1e-3)
    assert rk4.nfe == 16  # 4 steps x 4 stages
    out = flowkit.samplers.build("adaptive").sample(gaussian_velocity, noise())
    assert_gaussian(out, mean_tol=0.03, std_tol=0.02)


# -- divsde -----------------------------------------------------------------------------
def divsde_numpy(z1, z0_hat, n, eta, eps_list):
    """Algorithm 1 as written in the paper, independently in numpy."""
    z, dt = z1.copy(), 1.0 / n
    for i, k in enumerate(range(n - 1, 0, -1)):
        t = k / n
        z = (
            z
            + dt / (1 - t) * z
            + (2 * t * dt / (1 - t)) * ((1 - t) * z0_hat - z) / t**2
            + eta * eps_list[i] * np.sqrt(2 * t / (1 - t)) * np.sqrt(dt)
        )
    return z


@pytest.mark.parametrize("eta", [0.0, 0.7])
def test_divsde_matches_hand_reference_n3(eta):
    z1 = noise(5, 3, dtype=torch.float64)
    model = lambda z, t, cond=None: torch.tanh(z) * 2 + t[:, None]
    z0_hat = (z1 - model(z1, torch.ones(5))).numpy()
    # the sampler draws one N(0, I) tensor shaped like z per step, in step order
    g = torch.Generator().manual_seed(3)
    eps_list = [torch.randn(5, 3, generator=g, dtype=torch.float64).numpy() for _ in range(2)]
    sampler = flowkit.samplers.build("divsde", steps=3, eta=eta)
    res = sampler.run(model, z1, generator=torch.Generator().manual_seed(3), record=True)
    ref = divsde_numpy(z1.numpy(), z0_hat, 3, eta, eps_list)
    np.testing.assert_allclose(res.samples.numpy(), ref, rtol=1e-12, atol=1e-12)
    assert res.nfe == 1
    np.testing.assert_allclose(res.times.numpy(), [1.0, 2 / 3, 1 / 3])


def test_divsde_eta0_is_deterministic_and_lands_on_z0_hat():
    z1 = noise(64, 4)
    model = lambda z, t, cond=None: z - 1.5
    sampler = flowkit.samplers.build("divsde", steps=100, eta=0.0)
    a = sampler.sample(model, z1, generator=torch.Generator().manual_seed(1))
    b = sampler.sample(model, z1, generator=torch.Generator().manual_seed(2))
    assert torch.equal(a, b)
    assert float((a - 1.5).abs().max()) < 1e-5
    one = flowkit.samplers.build("divsde", steps=1, eta=0.5).sample(model, z1)
    assert torch.equal(one, z1 - model(z1, torch.ones(64)))


@pytest.mark.parametrize("steps,per_eta", [(10, 0.29), (100, 0.025)])
@pytest.mark.parametrize("eta", [0.1, 1.0])
def test_divsde_measured_diversity_matches_docstring(steps, per_eta, eta):
    # the sampler docstring: std(output - z0_hat) ~ 0.29 eta at N = 10 and 0.025 eta at N = 100 (2000 x 8).
    z1 = noise(2000, 8, seed=5, dtype=torch.float64)
    target = noise(2000, 8, seed=6, dtype=torch.float64)
    model = lambda z, t, cond=None: z - target  # z0_hat = target
    out = flowkit.samplers.build("divsde", steps=steps, eta=eta).sample(
        model, z1, generator=torch.Generator().manual_seed(7)
    )
    spread = float((out - target).std())
    assert spread == pytest.approx(per_eta * eta, rel=0.05)


# -- drift_sde --------------------------------------------------------------------------
def test_drift_sde_eta0_is_euler():
    z1 = noise(50, 3)
    model = lambda z, t, cond=None: torch.sin(z) * t[:, None]
    a = flowkit.samplers.build("drift_sde", steps=13, eta=0.0).sample(model, z1)
    b = flowkit.samplers.build("euler", steps=13).sample(model, z1)
    assert torch.equal(a, b)


@pytest.mark.parametrize("eta", [0.5, 1.0])
def test_drift_sde_recovers_gaussian(eta):
    out = flowkit.samplers.build("drift_sde", steps=200, eta=eta).sample(
        gaussian_velocity, noise(), generator=torch.Generator().manual_seed(4)
    )
    assert_gaussian(out)


def test_drift_sde_keeps_diversity_where_divsde_does_not():
    # Same z1 repeated: DivSDE's outputs stay within ~0.025 eta of z0_hat; drift_sde spreads.
    z1 = noise(1, 2, seed=9).expand(2000, 2).contiguous()
    g = lambda s: torch.Generator().manual_seed(s)
    div = flowkit.samplers.build("divsde", steps=100, eta=1.0).sample(gaussian_velocity, z1, generator=g(1))
    drift = flowkit.samplers.build("drift_sde", steps=100, eta=1.0).sample(gaussian_velocity, z1, generator=g(1))
    assert float(div.std(0).max()) < 0.03
    assert float(drift.std(0).min()) > 0.2  # data std is 0.5


# -- vp_sde / ve_sde --------------------------------------------------------------------
@pytest.mark.parametrize(
    "name,opts",
    [
        ("vp_sde", {"steps": 300}),
        ("vp_sde", {"steps": 300, "probability_flow": True}),
        ("ve_sde", {"steps": 300}),
    ],
)
def test_score_sde_samplers_recover_gaussian_with_exact_score(name, opts):
    sampler = flowkit.samplers.build(name, **opts)
    out = sampler.sample(gaussian_score(sampler.sde), noise(), generator=torch.Generator().manual_seed(1))
    assert_gaussian(out)
    assert sampler.nfe == opts["steps"]


@pytest.mark.slow
def test_ve_probability_flow_recovers_gaussian_with_exact_score():
    sampler = flowkit.samplers.build("ve_sde", steps=1000, probability_flow=True)
    out = sampler.sample(gaussian_score(sampler.sde), noise())
    assert_gaussian(out, std_tol=0.05)


def test_vp_sampler_with_wrapped_exact_noise_predictor():
    sde = VPSDE()
    score = gaussian_score(sde)
    eps_net = lambda z, t, cond=None: -score(z, t) * sde.marginal_std(t)[:, None]
    sampler = flowkit.samplers.build("vp_sde", steps=100)
    out = sampler.sample(noise_to_score(eps_net, sde), noise(), generator=torch.Generator().manual_seed(2))
    assert_gaussian(out)


def test_score_sampler_record_and_schedule_options():
    sampler = flowkit.samplers.build("ve_sde", steps=10, sigma_max=3.0, eps=0.01)
    assert isinstance(sampler.sde, VESDE) and sampler.sde.sigma_max == 3.0
    z1 = noise(8, 2)
    res = sampler.run(lambda z, t, cond=None: -z, z1, generator=torch.Generator().manual_seed(0), record=True)
    assert torch.allclose(res.trajectory[0], 3.0 * z1)  # VE prior: sigma_max * z1
    np.testing.assert_allclose(res.times.numpy(), np.linspace(1, 0.01, 11), atol=1e-6)
    vp = flowkit.samplers.build("vp_sde", beta_min=0.05, beta_max=10.0)
    assert (vp.sde.beta_min, vp.sde.beta_max) == (0.05, 10.0)
    # the last step is noise-free by default: with score 0 and VE (f = 0) nothing moves on it
    res = flowkit.samplers.build("ve_sde", steps=3).run(
        lambda z, t, cond=None: torch.zeros_like(z), z1, generator=torch.Generator().manual_seed(0), record=True
    )
    assert torch.equal(res.trajectory[-1], res.trajectory[-2])
    res = flowkit.samplers.build("ve_sde", steps=3, noise_last=True).run(
        lambda z, t, cond=None: torch.zeros_like(z), z1, generator=torch.Generator().manual_seed(0), record=True
    )
    assert not torch.equal(res.trajectory[-1], res.trajectory[-2])


# -- shared contract --------------------------------------------------------------------
def _model(z, t, cond=None):
    return 0.5 * z + (0.0 if cond is None else cond.to(z)[:, None])


@pytest.mark.parametrize(
    "name,opts",
    [
        ("euler", {}),
        ("adaptive", {}),
        ("adaptive", {"method": "bosh3"}),
        ("adaptive", {"method": "explicit_adams"}),
        ("adaptive", {"method": "rk4", "step_size": 0.3}),
        ("divsde", {}),
        ("drift_sde", {}),
        ("vp_sde", {"steps": 50}),
        ("ve_sde", {"steps": 50}),
    ],
)
def test_model_sees_per_sample_times_inside_0_1(name, opts):
    # dopri5 without step_t evaluates this field at t = -0.13 (it steps past the end)
    seen = []

    def model(z, t, cond=None):
        assert t.shape == (z.shape[0],) and t.dtype == z.dtype
        seen.append(t)
        return 3 * torch.sin(5 * z) + t[:, None]

    sampler = flowkit.samplers.build(name, **opts)
    sampler.sample(model, noise(100, 2), generator=torch.Generator().manual_seed(0))
    t_all = torch.cat(seen)
    assert float(t_all.min()) >= 0.0 and float(t_all.max()) <= 1.0 and len(seen) == sampler.nfe


@pytest.mark.parametrize("name", STOCHASTIC)
def test_generator_makes_samples_reproducible(name):
    sampler = flowkit.samplers.build(name, steps=20)
    z1 = noise(16, 3)
    a = sampler.sample(_model, z1, generator=torch.Generator().manual_seed(11))
    b = sampler.sample(_model, z1, generator=torch.Generator().manual_seed(11))
    c = sampler.sample(_model, z1, generator=torch.Generator().manual_seed(12))
    assert torch.equal(a, b) and not torch.equal(a, c)


@pytest.mark.parametrize("name", ["euler", "divsde", "drift_sde", "vp_sde", "ve_sde"])
@pytest.mark.parametrize("steps", [0, -3])
def test_bad_steps_name_the_argument(name, steps):
    with pytest.raises(ValueError, match="steps"):
        flowkit.samplers.build(name, steps=steps)


@pytest.mark.parametrize(
    "name,opts,arg",
    [
        ("divsde", {"eta": -0.1}, "eta"),
        ("drift_sde", {"eta": float("inf")}, "eta"),
        ("adaptive", {"method": "dopri6"}, "method"),
        ("adaptive", {"rtol": 0.0}, "rtol"),
        ("adaptive", {"atol": -1.0}, "atol"),
        ("adaptive", {"record_steps": 0}, "record_steps"),
        ("adaptive", {"step_size": 0.0}, "step_size"),
        ("vp_sde", {"eps": 1.0}, "eps"),
        ("vp_sde", {"eps": 0.0}, "eps"),
        ("vp_sde", {"beta_min": 30.0}, "beta_max"),
        ("ve_sde", {"sigma_max": 0.001}, "sigma_max"),
    ],
)
def test_bad_options_name_the_argument(name, opts, arg):
    with pytest.raises(ValueError, match=arg):
        flowkit.samplers.build(name, **opts)


def test_ill_typed_options_are_type_errors():
    with pytest.raises(TypeError, match="steps"):
        flowkit.samplers.build("euler", steps=2.5)
    with pytest.raises(TypeError, match="probability_flow"):
        flowkit.samplers.build("vp_sde", probability_flow="yes")


# -- callback's denoised estimates, against data concentrated at one point c ----------------
C = torch.tensor([[0.5, -1.5]], dtype=torch.float64)


def test_denoised_is_the_data_point_for_exact_velocity_and_divsde():
    exact_velocity = lambda z, t, cond=None: (z - C) / t[:, None]  # noqa: E731  (z_t = (1-t) c + t z1)
    for name in ("euler", "drift_sde", "divsde"):  # (adaptive would evaluate this field at t = 0)
        seen = []
        flowkit.samplers.build(name, steps=5).sample(
            exact_velocity,
            noise(4, 2, dtype=torch.float64),
            generator=torch.Generator().manual_seed(0),
            callback=seen.append,
        )
        assert seen, name
        for s in seen:
            torch.testing.assert_close(s["denoised"], C.expand(4, 2), rtol=1e-9, atol=1e-9, msg=name)


@pytest.mark.parametrize("sde", [VPSDE(beta_max=10.0), VESDE(sigma_max=5.0)])
def test_denoised_is_tweedies_estimate_for_score_samplers(sde):
    def exact_score(z, t, cond=None):  # p_t = N(alpha c, std^2 I)
        mean, std = sde.marginal_prob(C.expand_as(z), t)
        return -(z - mean) / std[:, None] ** 2

    name = "vp_sde" if isinstance(sde, VPSDE) else "ve_sde"
    seen = []
    sampler = flowkit.fit.build_sampler(name, flowkit.objectives.DenoisingScoreMatching(sde), steps=8)
    sampler.sample(
        exact_score, noise(4, 2, dtype=torch.float64), generator=torch.Generator().manual_seed(0), callback=seen.append
    )
    assert len(seen) == 8
    for s in seen:
        torch.testing.assert_close(s["denoised"], C.expand(4, 2), rtol=1e-7, atol=1e-7)
