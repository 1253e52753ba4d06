"""Couplers against independent references: brute force, the transport LP (scipy linprog,
HiGHS), LP duality for the semi-dual, and the permutation / label contracts."""

from __future__ import annotations

import itertools
import math
import sys

import numpy as np
import pytest
import torch
from scipy.optimize import linprog

import flowkit
from flowkit.couplers import auction
from flowkit.couplers import exact as exact_module
from flowkit.couplers.ctransform import CTransformOT, repair, semi_dual
from flowkit.couplers.exact import ExactOT, pairing_cost, solve_assignment

COUPLERS = ["random", "exact_ot", "ctransform_ot"]


# -- references -----------------------------------------------------------------------
def cost_matrix(a: torch.Tensor, b: torch.Tensor) -> np.ndarray:
    """Squared distances computed row by row in float64 (no matmul shortcut)."""
    a = a.reshape(a.shape[0], -1).double().numpy()
    b = b.reshape(b.shape[0], -1).double().numpy()
    return ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)


def brute_force_optimum(c: np.ndarray) -> float:
    n = c.shape[0]
    perms = np.array(list(itertools.permutations(range(n))))
    return float(c[np.arange(n), perms].sum(1).min())


def lp_optimum(c: np.ndarray):
    """Transport LP min <P, C>, P 1 = 1, P^T 1 = 1, P >= 0 (weights 1 per point)."""
    n = c.shape[0]
    rows = np.kron(np.eye(n), np.ones((1, n)))  # sum_j P_ij = 1
    cols = np.kron(np.ones((1, n)), np.eye(n))  # sum_i P_ij = 1
    res = linprog(c.ravel(), A_eq=np.vstack([rows, cols]), b_eq=np.ones(2 * n), bounds=(0, None), method="highs")
    assert res.status == 0, res.message
    return res


def recover_perm(z1: torch.Tensor, z1p: torch.Tensor) -> torch.Tensor:
    """Index p with z1p[i] == z1[p[i]] exactly; fails unless z1p is a row permutation of z1."""
    a, b = z1p.reshape(len(z1p), -1), z1.reshape(len(z1), -1)
    eq = (a[:, None, :] == b[None, :, :]).all(-1)
    assert bool((eq.sum(1) == 1).all()), "a paired row is not exactly one row of z1"
    p = eq.int().argmax(1)
    assert sorted(p.tolist()) == list(range(len(z1))), "some z1 row used twice"
    return p


def data(n, shape, dtype=torch.float64, seed=0, offset=0.0):
    g = torch.Generator().manual_seed(seed)
    z0 = torch.randn(n, *shape, generator=g, dtype=dtype) + offset
    z1 = torch.randn(n, *shape, generator=g, dtype=dtype) + offset / 2
    return z0, z1


# -- exact_ot -------------------------------------------------------------------------
@pytest.mark.parametrize("n", [2, 3, 5, 7])
@pytest.mark.parametrize("shape", [(2,), (15, 8)])
def test_exact_matches_brute_force(n, shape):
    for seed in range(3):
        z0, z1 = data(n, shape, seed=seed)
        _, z1p = flowkit.couplers.build("exact_ot").pair(z0, z1)
        got = float(((z0 - z1p) ** 2).sum())
        assert got == pytest.approx(brute_force_optimum(cost_matrix(z0, z1)), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("shape", [(15, 8), (2,)])  # gain form and low-D distance form
def test_exact_matches_transport_lp(dtype, shape):
    z0, z1 = data(20, shape, dtype=dtype, seed=1)
    _, z1p = flowkit.couplers.build("exact_ot").pair(z0, z1)
    c = cost_matrix(z0, z1)
    p = recover_perm(z1, z1p)
    assert c[np.arange(20), p.numpy()].sum() == pytest.approx(lp_optimum(c).fun, rel=1e-9)


def test_exact_float32_large_offset_is_still_optimal():
    """float32 input, data at means 1e3 and 5e2: centring keeps the float32 matmul exact enough.

    The naive float32 a @ b.T (no centring) measurably picks a worse pairing here, so
    this data can tell the two apart."""
    z0, z1 = data(256, (64,), dtype=torch.float32, seed=2, offset=1000.0)
    a, b = z0.double(), z1.double()
    opt = pairing_cost(a, b, ExactOT(precision="float64").assign(a, b))
    ours = pairing_cost(a, b, ExactOT().assign(z0, z1))  # auto -> float32 matmul
    naive = pairing_cost(a, b, solve_assignment(z0 @ z1.T))
    rand = pairing_cost(a, b, torch.arange(256))
    assert ours == pytest.approx(opt, rel=1e-7)
    assert (naive - opt) / (rand - opt) > 1e-2  # the reference can fail: naive loses > 1% of the OT gain


@pytest.mark.parametrize("offset", [0.0, 0.05, 0.3, 1000.0])
def test_exact_float32_above_d64_centres_only_where_the_mean_is_not_small(offset, monkeypatch):
    """D = 960 float32: batches with a small mean skip the centring copy, batches with a
    large one are centred; either way the pairing is the float64 optimum, and it is the
    pairing of the always-centred path."""
    z0, z1 = data(256, (960,), dtype=torch.float32, seed=5, offset=offset)
    a, b = z0.double(), z1.double()
    coupler = ExactOT()
    skipped = coupler._centred(z0, z1)[0].data_ptr() == z0.data_ptr()
    # |mean|^2 / mean square of z0: 0.05^2 / 1.0025 = 0.25% (skips), 0.3^2 / 1.09 = 8% (centres)
    assert skipped == (offset < 0.1)
    opt = pairing_cost(a, b, ExactOT(precision="float64").assign(a, b))
    ours = coupler.assign(z0, z1)
    assert pairing_cost(a, b, ours) == pytest.approx(opt, rel=1e-7)
    monkeypatch.setattr(exact_module, "UNCENTRED_MEAN_SHARE", -1.0)  # centre every batch
    assert torch.equal(ExactOT().assign(z0, z1), ours)


def test_exact_recovers_a_hidden_permutation():
    z0, _ = data(50, (3,), seed=3)
    hidden = torch.randperm(50, generator=torch.Generator().manual_seed(0))
    z1 = z0[hidden] + 1e-3  # z0[i] sits next to z1[inv[i]]
    _, z1p = flowkit.couplers.build("exact_ot").pair(z0, z1)
    torch.testing.assert_close(z1p, z0 + 1e-3)


# -- ctransform_ot --------------------------------------------------------------------
def test_semi_dual_weak_and_strong_duality():
    """F(f) <= OPT/N for any f; F(f*) = OPT/N at the LP's dual potentials f*."""
    z0, z1 = data(12, (2,), seed=4)
    c = cost_matrix(z0, z1)
    res = lp_optimum(c)
    n = 12
    ct = np.ascontiguousarray(c.T)
    f_star = res.eqlin.marginals[:n]
    value, _, _ = semi_dual(ct, f_star)
    assert value == pytest.approx(res.fun / n, rel=1e-9)
    rng = np.random.default_rng(0)
    for _ in range(20):
        assert semi_dual(ct, rng.normal(size=n) * 3)[0] <= res.fun / n + 1e-12


def test_semi_dual_gradient_is_a_supergradient():
    z0, z1 = data(10, (2,), seed=5)
    ct = np.ascontiguousarray(cost_matrix(z0, z1).T)
    rng = np.random.default_rng(1)
    for _ in range(20):
        f, h = rng.normal(size=10), rng.normal(size=10)
        v, g, _ = semi_dual(ct, f)
        assert semi_dual(ct, f + h)[0] <= v + g @ h + 1e-12  # concavity


def test_repair_gives_permutation_and_solves_residual_exactly():
    z0, z1 = data(7, (2,), seed=6)
    c = cost_matrix(z0, z1)
    rows = np.array([0, 0, 0, 1, 2, 3, 3])  # rows 0 and 3 over-full, 4..6 empty
    perm, conflicts = repair(c, rows)
    assert sorted(perm.tolist()) == list(range(7))
    assert conflicts == 5  # columns 0, 1, 2, 5, 6 went to over-full rows
    assert perm[1] == 3 and perm[2] == 4  # rows with exactly one column keep it
    r, cc = [0, 3, 4, 5, 6], [0, 1, 2, 5, 6]
    assert c[r, perm[r]].sum() == pytest.approx(brute_force_optimum(c[np.ix_(r, cc)]), rel=1e-12)


@pytest.mark.parametrize("shape", [(2,), (15, 8)])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("solver", ["torch", "scipy"])
def test_ctransform_is_permutation_within_tolerance(shape, dtype, solver):
    z0, z1 = data(96, shape, dtype=dtype, seed=7)
    c = flowkit.couplers.build("ctransform_ot", report_gap=True, solver=solver)
    a, z1p = c.pair(z0, z1)
    assert a is z0 and z1p.dtype == dtype and z1p.shape == z1.shape
    p = recover_perm(z1, z1p)
    cm = cost_matrix(z0, z1)
    opt = lp_optimum(cm).fun if shape == (2,) else brute_force_free_opt(cm)
    assert c.last_cost == pytest.approx(cm[np.arange(96), p.numpy()].sum(), rel=1e-9)
    assert c.last_exact_cost == pytest.approx(opt, rel=1e-6)
    assert c.last_gap == pytest.approx((c.last_cost - opt) / opt, abs=1e-6)
    assert 0 <= c.last_gap <= 5e-3
    assert isinstance(c.last_conflicts, int) and 0 <= c.last_conflicts <= 96
    assert c.last_iterations >= 1


def brute_force_free_opt(cm: np.ndarray) -> float:
    """Optimum by scipy's assignment solver on the row-by-row float64 matrix (a second
    route: no centring, no matmul)."""
    from scipy.optimize import linear_sum_assignment

    r, c = linear_sum_assignment(cm)
    return float(cm[r, c].sum())


def test_ctransform_gap_off_by_default_and_zero_on_identical_sets():
    z0, _ = data(40, (3,), seed=8)
    c = flowkit.couplers.build("ctransform_ot")
    c.pair(z0, z0.flip(0))
    assert c.last_gap is None and c.last_exact_cost is None
    c = flowkit.couplers.build("ctransform_ot", report_gap=True)
    _, z1p = c.pair(z0, z0.flip(0))
    assert c.last_exact_cost == 0.0 and c.last_gap == 0.0 and c.last_cost == 0.0
    torch.testing.assert_close(z1p, z0)


@pytest.mark.parametrize("solver", ["torch", "scipy"])
def test_ctransform_few_iterations_still_permutation(solver):
    z0, z1 = data(200, (8,), seed=9)
    c = flowkit.couplers.build("ctransform_ot", max_iter=3, report_gap=True, solver=solver)
    _, z1p = c.pair(z0, z1)
    recover_perm(z1, z1p)
    assert c.last_conflicts > 0  # 3 iterations do not converge: the repair did work
    assert c.last_gap >= 0


@pytest.mark.slow
@pytest.mark.parametrize("n,d", [(128, 64), (256, 64), (128, 7680), (256, 7680)])
def test_ctransform_gap_target(n, d):
    z0, z1 = data(n, (d,), dtype=torch.float32, seed=10)
    c = flowkit.couplers.build("ctransform_ot", report_gap=True)
    _, z1p = c.pair(z0, z1)
    recover_perm(z1, z1p)
    assert 0 <= c.last_gap <= 5e-3


# -- shapes, dtypes, labels -----------------------------------------------------------
@pytest.mark.parametrize("name", COUPLERS)
@pytest.mark.parametrize("shape", [(2,), (15, 8)])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_pair_returns_row_permutation(name, shape, dtype):
    z0, z1 = data(33, shape, dtype=dtype, seed=11)
    a, b = flowkit.couplers.build(name).pair(z0, z1, generator=torch.Generator().manual_seed(0))
    assert a is z0 and b.shape == z1.shape and b.dtype == dtype and b.device == z1.device
    recover_perm(z1, b)


@pytest.mark.parametrize("name", COUPLERS)
def test_labels_pair_within_label_optimally(name):
    g = torch.Generator().manual_seed(12)
    y = torch.tensor([2] * 9 + [0] * 6 + [5] + [1] * 8)[torch.randperm(24, generator=g)]  # one singleton
    z0, z1 = data(24, (15, 8), seed=12)
    a, b, y_out = flowkit.couplers.build(name).pair(z0, z1, y0=y, generator=g)
    assert a is z0 and y_out is y
    p = recover_perm(z1, b)
    for label in torch.unique(y):
        rows = (y == label).nonzero(as_tuple=True)[0]
        group_cols = p[rows]
        # the group received as many z1 rows as it has z0 rows (checked by the perm);
        # within the group the pairing is optimal for exact_ot / within 0.5% for ctransform
        cm = cost_matrix(z0[rows], z1[group_cols])
        got = float(np.trace(cm))
        opt = brute_force_free_opt(cm) if rows.numel() > 7 else brute_force_optimum(cm)
        if name == "exact_ot":
            assert got == pytest.approx(opt, rel=1e-12)
        elif name == "ctransform_ot":
            assert got <= opt * (1 + 5e-3) + 1e-12


def test_ctransform_stats_sum_over_label_groups():
    y = torch.tensor([0, 1, 1, 1, 0, 2, 1, 0, 0, 1])  # label 2 is a singleton
    z0, z1 = data(10, (2,), seed=13)
    c = flowkit.couplers.build("ctransform_ot", report_gap=True)
    _, b, _ = c.pair(z0, z1, y0=y)
    assert c.last_cost == pytest.approx(float(((z0 - b) ** 2).sum()), rel=1e-12)
    e = flowkit.couplers.build("exact_ot")
    _, be, _ = e.pair(z0, z1, y0=y)
    assert c.last_exact_cost == pytest.approx(float(((z0 - be) ** 2).sum()), rel=1e-12)


def test_random_is_seeded_uniform_permutation():
    c = flowkit.couplers.build("random")
    z0, z1 = data(6, (2,), seed=14)
    b1 = c.pair(z0, z1, generator=torch.Generator().manual_seed(3))[1]
    b2 = c.pair(z0, z1, generator=torch.Generator().manual_seed(3))[1]
    torch.testing.assert_close(b1, b2)
    # uniform over the 6 permutations of 3 rows: chi-square over 3000 draws
    x = torch.arange(3.0)[:, None]
    g = torch.Generator().manual_seed(4)
    counts: dict[tuple, int] = {}
    for _ in range(3000):
        key = tuple(c.pair(x, x, generator=g)[1].flatten().int().tolist())
        counts[key] = counts.get(key, 0) + 1
    assert len(counts) == 6
    chi2 = sum((v - 500) ** 2 / 500 for v in counts.values())
    assert chi2 < 20.5  # p = 0.001 for 5 degrees of freedom


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("name", COUPLERS)
def test_cuda_tensors_stay_on_device(name):
    z0, z1 = (t.cuda() for t in data(64, (15, 8), dtype=torch.float32, seed=15))
    y = (torch.arange(64) % 3).cuda()
    a, b, _ = flowkit.couplers.build(name).pair(z0, z1, y0=y)
    assert b.device == z1.device
    recover_perm(z1.cpu(), b.cpu())


# -- errors and registry --------------------------------------------------------------
@pytest.mark.parametrize("name", COUPLERS)
def test_bad_input_names_the_argument(name):
    c = flowkit.couplers.build(name)
    z = torch.randn(8, 3)
    with pytest.raises(ValueError, match="z1"):
        c.pair(z, torch.randn(7, 3))
    with pytest.raises(ValueError, match="z1"):
        c.pair(z, torch.randn(8, 4))
    bad = z.clone()
    bad[2, 1] = math.nan
    with pytest.raises(ValueError, match="z0"):
        c.pair(bad, z)
    bad[2, 1] = math.inf
    with pytest.raises(ValueError, match="z1"):
        c.pair(z, bad)
    with pytest.raises(ValueError, match="z0"):
        c.pair(torch.randn(0, 3), torch.randn(0, 3))
    with pytest.raises(ValueError, match="y0"):
        c.pair(z, z.clone(), y0=torch.zeros(7, dtype=torch.long))
    with pytest.raises(ValueError, match="y0"):
        c.pair(z, z.clone(), y0=torch.zeros(8, 1, 1, dtype=torch.long))


def test_option_values_are_checked():
    for opt, val in [("max_iter", 0), ("max_iter", -3), ("history", 0), ("tol", -1.0)]:
        with pytest.raises(ValueError, match=opt):
            flowkit.couplers.build("ctransform_ot", **{opt: val})
    with pytest.raises(TypeError, match="precision"):
        flowkit.couplers.build("exact_ot", precision="half")
    with pytest.raises(ValueError, match="precision"):
        ExactOT(precision="half")  # direct construction is checked too
    with pytest.raises(TypeError, match="report_gap"):
        flowkit.couplers.build("ctransform_ot", report_gap="yes")
    with pytest.raises(ValueError, match="report_gap"):
        CTransformOT(report_gap="yes")
    with pytest.raises(TypeError, match="solver"):
        flowkit.couplers.build("ctransform_ot", solver="adam")
    with pytest.raises(ValueError, match="solver"):
        CTransformOT(solver="adam")


def test_registry():
    assert set(COUPLERS) <= set(flowkit.couplers.names())
    assert isinstance(flowkit.couplers.build("exact_ot"), ExactOT)
    assert isinstance(flowkit.couplers.build("ctransform_ot", max_iter=10, tol=0), CTransformOT)
    with pytest.raises(TypeError, match="max_iters"):
        flowkit.couplers.build("ctransform_ot", max_iters=10)
    with pytest.raises(TypeError, match="reg"):
        flowkit.couplers.build("exact_ot", reg=0.1)
    with pytest.raises(KeyError) as err:
        flowkit.couplers.build("exact_ott")
    assert "did you mean 'exact_ot'" in str(err.value)
    assert "ctransform_ot" in str(err.value)  # lists the available names


# -- exact_ot on structured batches (the reduced-cost solve) ----------------------------
def _toy_batch(task: str, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    from flowkit.bench.toy2d import draw

    return draw(task, n, torch.Generator().manual_seed(seed))


def _lsa_optimum(c: np.ndarray) -> float:
    from scipy.optimize import linear_sum_assignment

    r, k = linear_sum_assignment(c)  # the unreduced float64 distances: an independent solve
    return float(c[r, k].sum())


@pytest.mark.parametrize("task", ["8gaussians-to-moons", "normal-to-8gaussians"])
@pytest.mark.parametrize("n", [64, 300])
def test_exact_is_optimal_on_clustered_toy_batches(task, n):
    for seed in range(2):
        z0, z1 = _toy_batch(task, n, seed)
        p = ExactOT().assign(z0, z1)
        c = cost_matrix(z0, z1)
        assert sorted(p.tolist()) == list(range(n))
        assert c[np.arange(n), p.numpy()].sum() == pytest.approx(_lsa_optimum(c), rel=1e-9)


@pytest.mark.parametrize("d", [2, 16, 64, 960])
def test_exact_is_optimal_on_gaussian_batches_at_every_form(d):
    z0, z1 = data(200, (d,), dtype=torch.float32, seed=4)
    p = ExactOT().assign(z0, z1)
    c = cost_matrix(z0, z1)
    assert c[np.arange(200), p.numpy()].sum() == pytest.approx(_lsa_optimum(c), rel=1e-7)  # float32 matmul


def test_exact_is_optimal_on_real_motion_frames(shared_data):
    from flowkit_motion.data import read_bvh

    bvh = sorted((shared_data / "bandai-namco-1-sample" / "data").glob("*.bvh"))[:2]
    frames = torch.cat([torch.as_tensor(np.asarray(read_bvh(f).positions, dtype=np.float64)).flatten(1) for f in bvh])
    g = torch.Generator().manual_seed(5)
    z0 = frames[torch.randperm(frames.shape[0], generator=g)[:128]]  # real poses (cm), D = joints x 3
    z1 = z0.mean(0) + z0.std(0) * torch.randn(z0.shape, generator=g, dtype=z0.dtype)
    p = ExactOT().assign(z0, z1)
    c = cost_matrix(z0, z1)
    assert c[np.arange(128), p.numpy()].sum() == pytest.approx(lp_optimum(c).fun, rel=1e-9)


def test_reduce_costs_keeps_the_optimal_permutation_and_zeroes_every_line():
    from scipy.optimize import linear_sum_assignment

    from flowkit.couplers.exact import reduce_costs

    rng = np.random.default_rng(0)
    c = rng.gamma(0.5, size=(40, 40)) * 100
    r = reduce_costs(c.copy())
    assert (r.min(0) == 0).all() and (r.min(1) == 0).all() and (r >= 0).all()
    _, k = linear_sum_assignment(r)
    assert c[np.arange(40), k].sum() == pytest.approx(_lsa_optimum(c), rel=1e-12)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_exact_sorts_one_dimensional_batches_optimally(dtype):
    g = torch.Generator().manual_seed(6)
    z0 = torch.cat([torch.randn(150, 1, generator=g), torch.zeros(20, 1)]).to(dtype)  # ties too
    z1 = (torch.rand(170, 1, generator=g) * 4 - 1).to(dtype)
    p = ExactOT().assign(z0, z1)
    c = cost_matrix(z0, z1)
    assert sorted(p.tolist()) == list(range(170))
    assert c[np.arange(170), p.numpy()].sum() == pytest.approx(_lsa_optimum(c), rel=1e-12)


# -- exact_ot's warm start across batches ------------------------------------------------
def _pot_optimum(c: np.ndarray) -> float:
    ot = pytest.importorskip("ot")
    w = np.full(c.shape[0], 1.0 / c.shape[0])
    return float(ot.emd2(w, w, c)) * c.shape[0]  # POT's network simplex: an independent solver


def _stream(family: str, n: int, d: int, seed: int, count: int):
    g = torch.Generator().manual_seed(seed)
    for _ in range(count):
        if family == "gauss":
            yield torch.randn(n, d, generator=g), torch.randn(n, d, generator=g)
        else:
            from flowkit.bench.toy2d import draw

            yield draw(family, n, g)


needs_numba = pytest.mark.skipif(not auction.available(), reason="needs a working numba (flowkit info says why not)")


@pytest.mark.parametrize(
    "options",
    [
        pytest.param({"solver": "scipy"}, id="scipy-warm-start"),
        pytest.param({"solver": "auction"}, id="auction", marks=needs_numba),
    ],
)
@pytest.mark.parametrize(
    "family,d",
    [
        ("8gaussians-to-moons", 2),
        ("normal-to-8gaussians", 2),
        ("gauss", 2),
        ("gauss", 16),
        ("gauss", 64),
        ("gauss", 960),
    ],
)
def test_exact_ot_stays_optimal_across_a_stream(options, family, d):
    solver, cold = ExactOT(**options), ExactOT(solver="scipy", warm_start=False)
    rel = 1e-7 if d > 16 else 1e-9  # float32 matmul in the gain form
    for z0, z1 in _stream(family, 200, d, seed=11, count=4):
        p = solver.assign(z0, z1)
        c = cost_matrix(z0, z1)
        assert sorted(p.tolist()) == list(range(200))
        got = c[np.arange(200), p.numpy()].sum()
        assert got == pytest.approx(_lsa_optimum(c), rel=rel)
        assert got == pytest.approx(_pot_optimum(c), rel=rel)
        # the optimum of continuous data is unique: a warm start or prices change the work, not the pairing
        assert torch.equal(p, cold.assign(z0, z1))


def test_warm_start_is_taken_on_clustered_batches_and_dropped_where_it_does_not_help():
    from flowkit.couplers.exact import WARM_START_PATIENCE, conflicts, reduce_costs

    clustered = ExactOT(solver="scipy")
    batches = list(_stream("normal-to-8gaussians", 300, 2, seed=2, count=3))
    clustered.assign(*batches[0])
    (ref,) = clustered._references.values()  # one reference for the one batch shape
    z0, z1 = batches[1]
    a, b = z0 - z0.mean(0), z1 - z1.mean(0)
    cost = torch.cdist(a.double(), b.double()).pow(2).numpy()
    warm = cost - clustered._row_potentials(ref, a)[:, None]
    warm = reduce_costs(warm - warm.min(0, keepdims=True))
    assert conflicts(warm) < 0.7 * conflicts(reduce_costs(cost.copy()))  # the estimate is informative
    clustered.assign(*batches[2])
    assert ref.cold_wins == 0

    gaussian = ExactOT(solver="scipy")
    for z0, z1 in _stream("gauss", 300, 2, seed=3, count=WARM_START_PATIENCE + 2):
        gaussian.assign(z0, z1)
    (ref,) = gaussian._references.values()
    assert ref.cold_wins == WARM_START_PATIENCE  # stopped estimating after that many


def test_warm_start_on_real_motion_frames_stays_optimal(shared_data):
    from flowkit_motion.data import read_bvh

    bvh = sorted((shared_data / "bandai-namco-1-sample" / "data").glob("*.bvh"))[:2]
    frames = torch.cat([torch.as_tensor(np.asarray(read_bvh(f).positions, dtype=np.float32)).flatten(1) for f in bvh])
    frames = frames[:, :16]  # the distance form, where the warm start runs
    g = torch.Generator().manual_seed(8)
    warm, cold = ExactOT(solver="scipy"), ExactOT(solver="scipy", warm_start=False)
    for _ in range(3):
        z0 = frames[torch.randperm(frames.shape[0], generator=g)[:200]]
        z1 = z0.mean(0) + z0.std(0) * torch.randn(z0.shape, generator=g)
        p = warm.assign(z0, z1)
        c = cost_matrix(z0, z1)
        assert c[np.arange(200), p.numpy()].sum() == pytest.approx(_pot_optimum(c), rel=1e-7)
        assert torch.equal(p, cold.assign(z0, z1))
    assert len(warm._references) == 1


def test_assignment_duals_are_feasible_tight_and_strongly_dual():
    from scipy.optimize import linear_sum_assignment

    from flowkit.couplers.exact import assignment_duals

    rng = np.random.default_rng(4)
    for c in (rng.gamma(0.5, size=(60, 60)) * 10, cost_matrix(*data(60, (2,), seed=9))):
        r, k = linear_sum_assignment(c)
        u, v = assignment_duals(c, k)
        assert (u[:, None] + v[None] - c).max() <= 1e-9  # feasible
        np.testing.assert_allclose(u + v[k], c[r, k], rtol=0, atol=1e-9)  # tight on the assignment
        assert u.sum() + v.sum() == pytest.approx(lp_optimum(c).fun, rel=1e-9)  # = the LP optimum
    with pytest.raises(ValueError, match="not an optimal assignment"):
        assignment_duals(np.array([[0.0, 1.0], [1.0, 0.0]]), np.array([1, 0]))


def test_identical_rows_get_partners_in_index_order_whatever_the_start():
    from flowkit.couplers.exact import canonical_ties

    g = torch.Generator().manual_seed(12)
    z0 = torch.randn(6, 2, generator=g)
    z0[3] = z0[0]
    z0[5] = z0[0]  # three identical data rows
    z1 = torch.randn(6, 2, generator=g)
    z1[4] = z1[1]  # two identical noise rows
    c = cost_matrix(z0, z1)
    perms = np.array(list(itertools.permutations(range(6))))
    costs = c[np.arange(6), perms].sum(1)
    optimal = perms[np.isclose(costs, costs.min(), rtol=1e-12, atol=0)]
    assert len(optimal) > 1  # the ties are real
    canon = {tuple(canonical_ties(p.copy(), z0, z1).tolist()) for p in optimal}
    assert len(canon) == 1
    (p,) = canon
    assert c[np.arange(6), list(p)].sum() == pytest.approx(costs.min(), rel=1e-12)
    assert tuple(ExactOT().assign(z0, z1).tolist()) == p


def test_only_truly_identical_rows_count_as_ties():
    from flowkit.couplers.exact import canonical_ties

    z1 = torch.tensor([[0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0], [5.0, 5.0, 5.0, 5.0]])
    # rows 0 and 1 agree in columns 0, 2 and 3 but not in column 1: not a tie
    z0 = torch.tensor([[0.0, 9.0, 0.0, 0.0], [0.0, -9.0, 0.0, 0.0], [5.0, 5.0, 5.0, 5.0]])
    assert canonical_ties(np.array([1, 0, 2]), z0, z1).tolist() == [1, 0, 2]
    # -0.0 and 0.0 are the same point
    z0 = torch.tensor([[-0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [5.0, 5.0, 5.0, 5.0]])
    assert canonical_ties(np.array([1, 0, 2]), z0, z1).tolist() == [0, 1, 2]


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_warm_start_on_cuda_keeps_its_reference_there_and_stays_optimal():
    warm = ExactOT(solver="scipy")
    for z0, z1 in _stream("normal-to-8gaussians", 200, 2, seed=13, count=3):
        p = warm.assign(z0.cuda(), z1.cuda())
        c = cost_matrix(z0, z1)
        assert c[np.arange(200), p.cpu().numpy()].sum() == pytest.approx(_lsa_optimum(c), rel=1e-9)
    (ref,) = warm._references.values()
    assert ref.points.is_cuda and ref.potentials.is_cuda and ref.cold_wins == 0


def test_warm_start_option_is_checked():
    with pytest.raises(ValueError, match="warm_start"):
        flowkit.couplers.build("exact_ot", warm_start="yes")


# -- exact_ot's auction prices ------------------------------------------------------------
@needs_numba
def test_auction_solver_is_optimal_on_real_motion_frames_with_ties(shared_data):
    from flowkit_motion.data import read_bvh

    bvh = sorted((shared_data / "bandai-namco-1-sample" / "data").glob("*.bvh"))[:2]
    frames = torch.cat([torch.as_tensor(np.asarray(read_bvh(f).positions, dtype=np.float64)).flatten(1) for f in bvh])
    g = torch.Generator().manual_seed(9)
    z0 = frames[torch.randperm(frames.shape[0], generator=g)[:150]]
    z0 = torch.cat([z0, z0[:50]])  # 50 poses twice: ties the auction bids on in every phase
    z1 = z0.mean(0) + z0.std(0) * torch.randn(z0.shape, generator=g, dtype=z0.dtype)
    p = ExactOT(solver="auction").assign(z0, z1)
    c = cost_matrix(z0, z1)
    assert c[np.arange(200), p.numpy()].sum() == pytest.approx(lp_optimum(c).fun, rel=1e-9)
    assert torch.equal(p, ExactOT(solver="scipy", warm_start=False).assign(z0, z1))  # canonical ties


@needs_numba
def test_auction_prices_are_epsilon_optimal_and_any_prices_stay_exact():
    rng = np.random.default_rng(3)
    c = rng.gamma(0.5, size=(120, 120)) * 10
    prices = auction.column_prices(c)
    # epsilon-complementary slackness of the last phase bounds the duality gap by N * eps
    u = (c + prices[None]).min(1)
    from scipy.optimize import linear_sum_assignment

    from flowkit.couplers.exact import reduce_costs

    r, k = linear_sum_assignment(c)
    opt = c[r, k].sum()
    dual = u.sum() - prices.sum()
    assert dual <= opt + 1e-9
    assert opt - dual <= 120 * auction.EPS_END * (c.max() - c.min()) + 1e-9
    # a budget of one bid per row stops the auction early: still the exact optimum after scipy
    early = auction.column_prices(c, bid_budget=1)
    _, k2 = linear_sum_assignment(reduce_costs(c + early[None, :]))
    assert c[np.arange(120), k2].sum() == pytest.approx(opt, rel=1e-12)
    assert not auction.column_prices(np.full((5, 5), 2.0)).any()


@needs_numba
def test_compiled_reduction_with_prices_equals_the_numpy_steps():
    """auction.reduce_by_prices (what exact_ot hands scipy) against numpy's reductions and
    the prices computed on their own: the same matrix, and the same optimum after scipy."""
    from scipy.optimize import linear_sum_assignment

    from flowkit.couplers.exact import reduce_costs

    rng = np.random.default_rng(5)
    c = rng.normal(size=(150, 150)) ** 2 * 7.0 + rng.normal(size=(150, 1)) * 100.0
    reduced = reduce_costs(c.copy())
    expected = reduce_costs(reduced + auction.column_prices(reduced)[None, :])
    got = auction.reduce_by_prices(c.copy())
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9)
    assert (got >= 0).all() and (got == 0).any(0).all() and (got == 0).any(1).all()
    r, k = linear_sum_assignment(c)
    _, k2 = linear_sum_assignment(got)
    assert c[np.arange(150), k2].sum() == pytest.approx(c[r, k].sum(), rel=1e-12)
    assert not auction.reduce_by_prices(np.full((4, 4), 3.0)).any()
    for bad in (c.astype(np.float32), c[:, :100].copy(), np.asfortranarray(c)):
        with pytest.raises(ValueError, match="square C-contiguous float64"):
            auction.reduce_by_prices(bad)


@needs_numba
def test_compiled_solve_is_the_exact_optimum_against_scipy_with_and_without_the_auction():
    """auction.solve (prices, then its own shortest-augmenting-path finish) against scipy's
    optimum on random, tie-heavy, constant, tiny and rounded 2-D-distance matrices; with
    ``bid_budget=0`` the finish alone does all the work."""
    from scipy.optimize import linear_sum_assignment

    rng = np.random.default_rng(11)
    for trial in range(240):
        n = int(rng.integers(1, 90))
        kind = trial % 5
        if kind == 0:
            c = rng.random((n, n))
        elif kind == 1:  # many equal optima
            c = rng.integers(0, 3, (n, n)).astype(float)
        elif kind == 2:
            c = np.full((n, n), 5.0)
        elif kind == 3:  # targets on a grid: repeated distances
            x, y = rng.normal(size=(n, 2)), np.round(rng.normal(size=(n, 2)), 1)
            c = ((x[:, None] - y[None]) ** 2).sum(-1)
        else:
            c = rng.gamma(0.3, size=(n, n)) * 1e3 - 7.0
        r, k = linear_sum_assignment(c)
        for budget in (0, auction.BID_BUDGET):
            p = auction.solve(c.copy(), bid_budget=budget)
            assert p.dtype == np.int64 and sorted(p.tolist()) == list(range(n))
            assert c[np.arange(n), p].sum() == pytest.approx(c[r, k].sum(), rel=1e-12, abs=1e-9)
    c = np.array([[0.0, 1.0], [np.nan, 2.0]])
    with pytest.raises(ValueError, match="finite"):
        auction.solve(c)
    with pytest.raises(ValueError, match="square C-contiguous float64"):
        auction.solve(np.zeros((3, 3), dtype=np.float32))


def test_solver_option_is_checked_and_names_why_the_compiled_solver_is_missing(monkeypatch, capsys):
    with pytest.raises(ValueError, match="option 'solver' must be one of 'auto', 'auction', 'scipy'"):
        flowkit.couplers.build("exact_ot", solver="simplex")
    monkeypatch.setitem(sys.modules, "numba", None)  # numba not importable
    monkeypatch.setattr(auction, "_status", None)  # probe again in this process (restored afterwards)
    monkeypatch.setattr(auction, "_kernels", {})
    assert not auction.available()
    assert capsys.readouterr().err.count("falls back to scipy") == 1
    with pytest.raises(ValueError, match="needs a working numba, but numba unusable"):
        flowkit.couplers.build("exact_ot", solver="auction")
    z0, z1 = data(100, (2,), seed=7)
    p = flowkit.couplers.build("exact_ot").assign(z0, z1)  # auto: scipy alone
    c = cost_matrix(z0, z1)
    assert c[np.arange(100), p.numpy()].sum() == pytest.approx(_lsa_optimum(c), rel=1e-12)
