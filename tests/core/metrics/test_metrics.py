"""Known-answer tests for flowkit.metrics against closed forms and independent references."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import scipy.spatial.distance
import torch

from flowkit import metrics as M


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def random_psd(d: int, rank: int, seed: int) -> torch.Tensor:
    a = torch.randn(d, rank, generator=gen(seed), dtype=torch.float64)
    return a @ a.T / rank


# ---------------------------------------------------------------- FID
def fid_scipy(mu1, s1, mu2, s2) -> float:
    """The textbook implementation (pytorch-fid) with scipy.linalg.sqrtm, as a reference."""
    covmean = scipy.linalg.sqrtm(s1.numpy() @ s2.numpy())
    covmean = covmean.real
    diff = (mu1 - mu2).numpy()
    return float(diff @ diff + np.trace(s1.numpy()) + np.trace(s2.numpy()) - 2 * np.trace(covmean))


@pytest.mark.parametrize("d", [2, 8, 30])
def test_frechet_matches_scipy_sqrtm_full_rank(d):
    mu1 = torch.randn(d, generator=gen(1), dtype=torch.float64)
    mu2 = torch.randn(d, generator=gen(2), dtype=torch.float64)
    s1, s2 = random_psd(d, 2 * d, 3), random_psd(d, 2 * d, 4)
    assert M.frechet_distance(mu1, s1, mu2, s2) == pytest.approx(fid_scipy(mu1, s1, mu2, s2), rel=1e-8, abs=1e-9)


def test_frechet_diagonal_closed_form():
    # commuting covariances: Tr((S1 S2)^1/2) = sum sqrt(a_i b_i), FID = |dmu|^2 + sum (sqrt a - sqrt b)^2
    a = torch.tensor([1.0, 4.0, 0.25, 9.0], dtype=torch.float64)
    b = torch.tensor([4.0, 1.0, 1.0, 0.0], dtype=torch.float64)  # one zero variance: rank deficient
    mu1 = torch.tensor([0.0, 1.0, 2.0, 3.0], dtype=torch.float64)
    mu2 = torch.tensor([1.0, 1.0, 0.0, 3.0], dtype=torch.float64)
    expected = float(((mu1 - mu2) ** 2).sum() + ((a.sqrt() - b.sqrt()) ** 2).sum())
    assert M.frechet_distance(mu1, torch.diag(a), mu2, torch.diag(b)) == pytest.approx(expected, abs=1e-10)


def test_frechet_rank_deficient_is_real_and_nonnegative():
    # N < D covariances: sqrtm of S1 S2 is ill conditioned; ours must stay real, >= 0 and symmetric
    s1, s2 = random_psd(30, 5, 7), random_psd(30, 5, 8)
    mu = torch.zeros(30, dtype=torch.float64)
    ab = M.frechet_distance(mu, s1, mu, s2)
    ba = M.frechet_distance(mu, s2, mu, s1)
    assert ab >= 0 and math.isfinite(ab)
    assert ab == pytest.approx(ba, rel=1e-8)
    assert M.frechet_distance(mu, s1, mu, s1) == pytest.approx(0.0, abs=1e-9)


def test_fid_of_gaussian_samples_approaches_closed_form():
    d, n = 4, 200_000
    g = gen(11)
    l1 = torch.tensor([[1.0, 0, 0, 0], [0.5, 1.0, 0, 0], [0, 0.3, 0.7, 0], [0.2, 0, 0, 1.5]], dtype=torch.float64)
    l2 = torch.diag(torch.tensor([0.5, 2.0, 1.0, 1.0], dtype=torch.float64))
    mu1 = torch.tensor([0.0, 0.0, 1.0, 0.0], dtype=torch.float64)
    mu2 = torch.tensor([1.0, -1.0, 1.0, 0.5], dtype=torch.float64)
    x = torch.randn(n, d, generator=g, dtype=torch.float64) @ l1.T + mu1
    y = torch.randn(n, d, generator=g, dtype=torch.float64) @ l2.T + mu2
    closed = fid_scipy(mu1, l1 @ l1.T, mu2, l2 @ l2.T)
    assert M.fid(x, y) == pytest.approx(closed, rel=0.02)
    assert M.fid(x, x) == pytest.approx(0.0, abs=1e-9)


def test_fid_rejects_bad_input():
    x = torch.randn(10, 3)
    with pytest.raises(ValueError, match="x has feature dimension 3 but y has 4"):
        M.fid(x, torch.randn(10, 4))
    bad = x.clone()
    bad[3, 1] = float("nan")
    with pytest.raises(ValueError, match="y contains 1 NaN"):
        M.fid(x, bad)
    with pytest.raises(ValueError, match=r"x must be a \(N, D\)"):
        M.fid(torch.randn(2, 3, 4), x)
    with pytest.raises(ValueError, match="at least 2 rows"):
        M.fid(torch.randn(1, 3), x)


# ---------------------------------------------------------------- KID
def mmd2_unbiased_reference(x: np.ndarray, y: np.ndarray) -> float:
    """Direct unbiased MMD^2 with k(a,b) = (a.b/d + 1)^3, looping over the estimator's terms."""
    d = x.shape[1]
    k = lambda a, b: (a @ b.T / d + 1) ** 3  # noqa: E731
    m = len(x)
    kxx, kyy, kxy = k(x, x), k(y, y), k(x, y)
    off = lambda K: (K.sum() - np.trace(K)) / (m * (m - 1))  # noqa: E731
    return off(kxx) + off(kyy) - 2 * kxy.mean()


def test_kid_full_subset_matches_direct_estimator():
    # subset_size = N without replacement is the whole set: the estimate must equal the direct formula
    x = torch.randn(150, 6, generator=gen(1), dtype=torch.float64)
    y = torch.randn(150, 6, generator=gen(2), dtype=torch.float64) * 1.3 + 0.2
    ref = mmd2_unbiased_reference(x.numpy(), y.numpy())
    assert M.kid(x, y, num_subsets=3, subset_size=150) == pytest.approx(ref, rel=1e-10)


def test_kid_subset_average_matches_reference_on_the_same_subsets():
    # reproduce the subsets independently: first m of argsort(rand) per subset, drawn as kid draws them
    x = torch.randn(120, 5, generator=gen(3), dtype=torch.float64)
    y = torch.randn(100, 5, generator=gen(4), dtype=torch.float64) + 0.3
    g = gen(9)
    ix = torch.rand(4, 120, generator=g).argsort(1)[:, :50]
    iy = torch.rand(4, 100, generator=g).argsort(1)[:, :50]
    ref = np.mean([mmd2_unbiased_reference(x[ix[s]].numpy(), y[iy[s]].numpy()) for s in range(4)])
    assert M.kid(x, y, num_subsets=4, subset_size=50, generator=gen(9)) == pytest.approx(ref, rel=1e-10)


def test_kid_near_zero_for_one_distribution_and_positive_for_shifted():
    g = gen(5)
    a, b = torch.randn(1000, 30, generator=g), torch.randn(1000, 30, generator=g)
    same = M.kid(a, b, num_subsets=50, subset_size=500, seed=1)
    shifted = M.kid(a, b + 0.5, num_subsets=50, subset_size=500, seed=1)
    assert abs(same) < 0.005
    assert shifted > 0.05 and shifted > 20 * abs(same)


def test_stratified_kid_removes_the_label_matching_bias():
    # 4 well-separated classes, two INDEPENDENT sets with the same fixed class counts
    means = 3 * torch.randn(4, 10, generator=gen(20))
    labels = torch.arange(4).repeat_interleave(25)
    plain, strat = [], []
    for t in range(40):
        g = gen(100 + t)
        a = means[labels] + torch.randn(100, 10, generator=g)
        b = means[labels] + torch.randn(100, 10, generator=g)
        plain.append(M.kid(a, b, num_subsets=1))
        strat.append(M.kid(a, b, labels_x=labels, labels_y=labels))
    plain_t, strat_t = torch.tensor(plain), torch.tensor(strat)
    sem = float(strat_t.std() / math.sqrt(40))
    assert float(plain_t.mean()) < -10 * sem  # the plain estimator is clearly biased low here
    assert abs(float(strat_t.mean())) < 3 * sem  # the stratified one is not


def test_stratified_kid_matches_a_direct_weighted_mixture_estimate():
    x = torch.randn(30, 3, generator=gen(1), dtype=torch.float64)
    y = torch.randn(30, 3, generator=gen(2), dtype=torch.float64) + 0.5
    lab = torch.tensor([0] * 10 + [1] * 20)
    k = lambda a, b: (a @ b.T / 3 + 1) ** 3  # noqa: E731
    w = {0: 10 / 30, 1: 20 / 30}

    def within(z):  # sum_c,c' w_c w_c' * mean over distinct pairs of block (c, c')
        tot = 0.0
        for c in (0, 1):
            for d in (0, 1):
                blk = k(z[lab == c], z[lab == d])
                mean = (blk.sum() - blk.diag().sum()) / (blk.numel() - blk.shape[0]) if c == d else blk.mean()
                tot += w[c] * w[d] * float(mean)
        return tot

    ref = within(x) + within(y) - 2 * float(k(x, y).mean())
    assert M.kid(x, y, labels_x=lab, labels_y=lab) == pytest.approx(ref, rel=1e-10)
    with pytest.raises(ValueError, match="same class counts"):
        M.kid(x, y, labels_x=lab, labels_y=lab.flip(0).roll(1) * 0)


def test_kid_rejects_oversized_subsets():
    with pytest.raises(ValueError, match="subset_size=200 exceeds"):
        M.kid(torch.randn(100, 3), torch.randn(300, 3), subset_size=200)
    with pytest.raises(ValueError, match="num_subsets"):
        M.kid(torch.randn(100, 3), torch.randn(100, 3), num_subsets=0)


# ---------------------------------------------------------------- precision / recall
def pr_reference(real: np.ndarray, fake: np.ndarray, k: int = 3) -> tuple[float, float]:
    """Kynkaanniemi et al. written as loops over points with scipy distances."""

    def radii(x):
        d = scipy.spatial.distance.cdist(x, x)
        return np.array([np.sort(row)[k] for row in d])  # index 0 is the point itself

    rr, rf = radii(real), radii(fake)
    d = scipy.spatial.distance.cdist(fake, real)
    precision = np.mean([any(d[i, j] <= rr[j] for j in range(len(real))) for i in range(len(fake))])
    recall = np.mean([any(d[i, j] <= rf[i] for i in range(len(fake))) for j in range(len(real))])
    return float(precision), float(recall)


def test_precision_recall_matches_loop_reference():
    real = torch.randn(120, 4, generator=gen(1), dtype=torch.float64)
    fake = torch.randn(90, 4, generator=gen(2), dtype=torch.float64) * 0.5 + 1.5
    p, r = M.precision_recall(real, fake, k=3, chunk=17)  # chunk not dividing N exercises the blocks
    rp, rr = pr_reference(real.numpy(), fake.numpy())
    assert (p, r) == pytest.approx((rp, rr), abs=1e-12)
    assert 0 < p < 1 and 0 < r < 1


def test_precision_recall_identical_sets_and_far_sets():
    x = torch.randn(500, 30, generator=gen(3))
    assert M.precision_recall(x, x.clone()) == (1.0, 1.0)
    assert M.precision_recall(x, x + 100.0) == (0.0, 0.0)


def test_precision_recall_mode_collapse_keeps_precision_loses_recall():
    real = torch.randn(800, 2, generator=gen(4))
    fake = real[real[:, 0] > 0.5]  # a real sub-region: precise but not covering
    p, r = M.precision_recall(real, fake)
    assert p == 1.0 and r < 0.6


def test_precision_recall_rejects_too_few_points():
    with pytest.raises(ValueError, match="k=3 needs more than 3 points"):
        M.precision_recall(torch.randn(3, 2), torch.randn(10, 2))


# ---------------------------------------------------------------- diversity / multimodality
def test_diversity_on_a_simplex_is_exact():
    # all distinct pairs of scaled one-hot vectors are s * sqrt(2) apart
    assert M.diversity(2.5 * torch.eye(250), seed=3) == pytest.approx(2.5 * math.sqrt(2), abs=1e-12)


def test_diversity_of_gaussians_matches_chi_mean():
    # x - y ~ N(0, 2 I_d): E|x - y| = sqrt(2) * sqrt(2) Gamma((d+1)/2) / Gamma(d/2)
    d = 30
    x = torch.randn(20_000, d, generator=gen(6))
    expected = math.sqrt(2) * math.sqrt(2) * math.exp(math.lgamma((d + 1) / 2) - math.lgamma(d / 2))
    assert M.diversity(x, num_pairs=20_000, seed=0) == pytest.approx(expected, rel=0.01)


def test_diversity_never_pairs_a_sample_with_itself():
    # two distinct points only: every valid pair has distance exactly |a - b| = 5
    x = torch.tensor([[0.0, 0.0], [3.0, 4.0]])
    assert M.diversity(x, num_pairs=2, seed=1) == pytest.approx(5.0)


def test_multimodality_on_constructed_classes():
    # class c: 25 one-hot vectors scaled by (c + 1) -> every same-class pair is (c+1) sqrt 2 apart
    x = torch.cat([(c + 1) * torch.eye(75)[25 * c : 25 * (c + 1)] for c in range(3)])
    labels = torch.arange(3).repeat_interleave(25)
    perm = torch.randperm(75, generator=gen(0))  # order must not matter
    expected = math.sqrt(2) * (1 + 2 + 3) / 3
    assert M.multimodality(x[perm], labels[perm], seed=2) == pytest.approx(expected, abs=1e-12)


def test_multimodality_and_diversity_errors():
    x = torch.randn(30, 3)
    labels = torch.tensor([0] * 25 + [1] * 5)
    with pytest.raises(ValueError, match="at least 20 samples of class 1, got 5"):
        M.multimodality(x, labels)
    with pytest.raises(ValueError, match=r"classes \[2\] have no samples"):
        M.multimodality(x, torch.tensor([0] * 15 + [1] * 15), num_pairs=5, num_classes=3)
    with pytest.raises(ValueError, match="needs at least 200 samples, got 30"):
        M.diversity(x)
    with pytest.raises(ValueError, match="labels must have shape"):
        M.multimodality(x, labels[:10])


# ---------------------------------------------------------------- accuracy
def test_accuracy_logits_and_classes():
    logits = torch.tensor([[3.0, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 1.0], [1.0, 2.0, 0.0]])
    labels = torch.tensor([0, 1, 1, 0])
    assert M.accuracy(logits, labels) == 0.5
    assert M.accuracy(torch.tensor([0, 1, 2, 1]), labels) == 0.5
    cm = M.confusion_matrix(logits, labels, 3)
    assert cm.tolist() == [[1, 1, 0], [0, 1, 1], [0, 0, 0]]
    with pytest.raises(ValueError, match="labels must have shape"):
        M.accuracy(logits, labels[:3])


# ---------------------------------------------------------------- repeats
def test_mean_interval_is_196_std_over_sqrt_r():
    vals = np.random.default_rng(0).normal(3.0, 2.0, size=20)
    est = M.mean_interval(vals.tolist())
    assert est.mean == pytest.approx(vals.mean())
    assert est.interval == pytest.approx(1.96 * vals.std(ddof=1) / math.sqrt(20))


def test_repeat_uses_distinct_seeds_and_covers_the_truth():
    # the mean of 20 U(0,1) draws repeated: each repeat sees a different seed
    est = M.repeat(lambda g: float(torch.rand(50, generator=g).mean()), repeats=20, seed=0)
    assert len(set(est.values)) == 20
    assert abs(est.mean - 0.5) < 3 * est.interval
    assert est.interval == pytest.approx(1.96 * np.std(est.values, ddof=1) / math.sqrt(20))
    both = M.repeat(lambda g: {"a": 1.0, "b": float(torch.rand((), generator=g))}, repeats=5)
    assert both["a"].mean == 1.0 and both["a"].interval == 0.0 and both["b"].interval > 0


def test_repeat_of_metrics_is_reproducible():
    x = torch.randn(300, 8, generator=gen(1))
    f = lambda g: M.diversity(x, generator=g)  # noqa: E731
    assert M.repeat(f, repeats=4, seed=7).values == M.repeat(f, repeats=4, seed=7).values
