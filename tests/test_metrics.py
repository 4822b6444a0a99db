"""Tests of the pure metric functions in ``wat.metrics`` (hand-computed values and brute-force references)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from wat.metrics import (
    accuracy,
    ade,
    ade_dtw,
    ci95,
    diversity,
    diversity_dtw,
    dtw,
    dtw_fastdtw,
    feature_statistics,
    format_mean_std,
    frechet_distance,
    mean_std,
    stop_frames,
    stop_lengths,
    window_variance,
)

# --------------------------------------------------------------------------------------------------
# Reference implementations (straightforward loops)
# --------------------------------------------------------------------------------------------------


def _stop_reference(
    motion: np.ndarray, q: int, threshold: float, min_len: int
) -> tuple[np.ndarray, np.ndarray]:
    """Loop version of the official get_stop_sign: returns (v (B, T), stop (B,))."""
    b, t, _ = motion.shape
    v = np.zeros((b, t))
    stop = np.full(b, t - 1)
    for r in range(b):
        for j in range(t):
            win = np.stack([motion[r, min(j + s, t - 1)] for s in range(q)])
            v[r, j] = np.mean([np.linalg.norm(f - win.mean(axis=0)) for f in win])
        for j in range(t):
            if v[r, j] < threshold and j >= min_len - 1:
                stop[r] = j
                break
    return v, stop


def _dtw_reference(a: np.ndarray, b: np.ndarray) -> tuple[float, int]:
    """O(T1·T2) Python DTW, Euclidean frame cost, ties: diagonal, then (i, j-1), then (i-1, j)."""
    n1, n2 = len(a), len(b)
    acc = np.full((n1 + 1, n2 + 1), np.inf)
    length = np.zeros((n1 + 1, n2 + 1), dtype=np.int64)
    acc[0, 0] = 0.0
    for i in range(1, n1 + 1):
        for j in range(1, n2 + 1):
            best_c, best_l = acc[i - 1, j - 1], length[i - 1, j - 1]
            for c, ln in ((acc[i, j - 1], length[i, j - 1]), (acc[i - 1, j], length[i - 1, j])):
                if c < best_c:
                    best_c, best_l = c, ln
            acc[i, j] = float(np.linalg.norm(a[i - 1] - b[j - 1])) + best_c
            length[i, j] = best_l + 1
    return float(acc[n1, n2]), int(length[n1, n2])


def _random_pairs(rng: np.random.Generator, p: int, t1: int, t2: int, d: int, integer: bool):
    if integer:  # many exact ties
        a = rng.integers(0, 3, (p, t1, d)).astype(np.float64)
        b = rng.integers(0, 3, (p, t2, d)).astype(np.float64)
    else:
        a = rng.normal(size=(p, t1, d))
        b = rng.normal(size=(p, t2, d))
    la = rng.integers(1, t1 + 1, p)
    lb = rng.integers(1, t2 + 1, p)
    return a, b, la, lb


# --------------------------------------------------------------------------------------------------
# Stop criterion (eq. 8; docs/official-code.md, "Evaluation: stop criterion")
# --------------------------------------------------------------------------------------------------


def test_window_variance_hand_computed_1d_q2() -> None:
    motion = torch.tensor([[[0.0], [2.0], [2.0], [5.0]]])
    # j=0: {0,2} -> mean 1 -> (1+1)/2; j=1: {2,2} -> 0; j=2: {2,5} -> 1.5; j=3: clipped {5,5} -> 0.
    torch.testing.assert_close(window_variance(motion, 2), torch.tensor([[1.0, 0.0, 1.5, 0.0]]))


def test_window_variance_uses_l2_norm() -> None:
    motion = torch.tensor([[[0.0, 0.0], [3.0, 4.0]]], dtype=torch.float64)
    # mean (1.5, 2): both frames at distance 2.5 (L1 would give 3.5, squared 6.25).
    torch.testing.assert_close(window_variance(motion, 2), torch.tensor([[2.5, 0.0]], dtype=torch.float64))


def test_stop_frames_hand_computed_1d() -> None:
    motion = torch.tensor([[[0.0], [2.0], [2.0], [5.0]]])  # v = [1, 0, 1.5, 0]
    assert stop_frames(motion, 2, 0.5, 1).tolist() == [1]
    assert stop_frames(motion, 2, 2.0, 1).tolist() == [0]
    assert stop_frames(motion, 2, 0.5, 3).tolist() == [3]  # j >= min_len - 1 = 2 -> v_3 = 0
    assert stop_frames(motion, 2, 0.0, 1).tolist() == [3]  # strict '<': no candidate -> T - 1
    assert stop_frames(motion, 2, 0.5, 1).dtype == torch.int64


def test_stop_frames_freeze_and_min_len() -> None:
    g = torch.Generator().manual_seed(0)
    t, f = 30, 12
    moving = torch.randn(3, t, 4, generator=g).cumsum(dim=1)
    frozen = moving.clone()
    frozen[:, f:] = frozen[:, f : f + 1]
    assert stop_frames(frozen, 5, 1e-3, 1).tolist() == [f] * 3
    assert stop_frames(frozen, 5, 1e-3, f + 1).tolist() == [f] * 3  # j = f is the first allowed frame
    assert stop_frames(frozen, 5, 1e-3, 20).tolist() == [19] * 3  # min_len counted on the full timeline
    assert stop_frames(moving, 5, 1e-3, 1).tolist() == [t - 1] * 3  # never freezes
    both = torch.cat([frozen[:1], moving[:1]])
    assert stop_frames(both, 5, 1e-3, 5).tolist() == [f, t - 1]


def test_stop_frames_matches_loop_reference() -> None:
    rng = np.random.default_rng(1)
    motion = rng.normal(scale=0.05, size=(6, 25, 3)).cumsum(axis=1)
    motion[:, 15:20] = motion[:, 15:16]  # a pause in the middle
    motion[3, 8:] = motion[3, 8:9]
    for q, min_len in ((3, 1), (5, 10), (1, 4)):
        v_ref, _ = _stop_reference(motion, q, 0.0, min_len)
        thr = float(np.median(v_ref))
        v_ref, stop_ref = _stop_reference(motion, q, thr, min_len)
        x = torch.from_numpy(motion)
        np.testing.assert_allclose(window_variance(x, q).numpy(), v_ref, rtol=1e-12, atol=1e-14)
        assert stop_frames(x, q, thr, min_len).tolist() == stop_ref.tolist()


def test_stop_lengths() -> None:
    assert stop_lengths(torch.tensor([30, 24, 100]), 25).tolist() == [6, 0, 76]
    assert stop_lengths(torch.tensor([30]), 25).dtype == torch.int64


# --------------------------------------------------------------------------------------------------
# DTW
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("impl", ["numba", "torch"])
@pytest.mark.parametrize("integer", [False, True])
@pytest.mark.parametrize("chunk", [None, 7])
def test_dtw_matches_brute_force_float64(integer: bool, chunk: int | None, impl: str) -> None:
    rng = np.random.default_rng(2 + integer)
    a, b, la, lb = _random_pairs(rng, 20, 12, 10, 1 if integer else 3, integer)
    cost, plen = dtw(
        torch.from_numpy(a), torch.from_numpy(b), torch.from_numpy(la), torch.from_numpy(lb), chunk, impl=impl
    )
    assert cost.dtype == torch.float64 and plen.dtype == torch.int64
    for p in range(len(a)):
        rc, rl = _dtw_reference(a[p, : la[p]], b[p, : lb[p]])
        assert cost[p].item() == pytest.approx(rc, rel=1e-10, abs=1e-10), p
        assert plen[p].item() == rl, p


@pytest.mark.parametrize("integer", [False, True])
def test_dtw_matches_brute_force_float32(integer: bool) -> None:
    rng = np.random.default_rng(4 + integer)
    a, b, la, lb = _random_pairs(rng, 20, 11, 12, 1 if integer else 2, integer)
    ta, tb = torch.from_numpy(a).float(), torch.from_numpy(b).float()
    cost, plen = dtw(ta, tb, torch.from_numpy(la), torch.from_numpy(lb), chunk=5)
    assert cost.dtype == torch.float32
    for p in range(len(a)):
        rc, rl = _dtw_reference(ta[p, : la[p]].double().numpy(), tb[p, : lb[p]].double().numpy())
        assert cost[p].item() == pytest.approx(rc, rel=1e-5, abs=1e-5), p
        assert plen[p].item() == rl, p


def test_dtw_hand_made_1d() -> None:
    cases = [
        ([0, 2], [0, 1, 2], 1.0, 3),
        ([0, 0, 3], [0, 3, 3], 0.0, 4),  # (0,0) (1,0) (2,1) (2,2)
        # At the last cell, (i, j-1) and (i-1, j) tie at 1 below the diagonal's 3: (i, j-1) wins -> 4 cells
        # (preferring (i-1, j) would give 5 cells at the same cost 3).
        ([0, 2, 0], [0, 1, 0, 2], 3.0, 4),
    ]
    for xa, xb, c_ref, l_ref in cases:
        a = torch.zeros(1, 5, 1)
        b = torch.zeros(1, 6, 1)
        a[0, : len(xa), 0] = torch.tensor(xa, dtype=torch.float32)
        b[0, : len(xb), 0] = torch.tensor(xb, dtype=torch.float32)
        cost, plen = dtw(a, b, torch.tensor([len(xa)]), torch.tensor([len(xb)]))
        assert cost.item() == pytest.approx(c_ref, abs=1e-6)
        assert plen.item() == l_ref


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dtw_identical_sequences(dtype: torch.dtype) -> None:
    g = torch.Generator().manual_seed(3)
    x = torch.randn(4, 9, 5, generator=g).cumsum(dim=1).to(dtype)
    lens = torch.tensor([9, 7, 1, 4])
    cost, plen = dtw(x, x.clone(), lens, lens)
    # Matmul-mode cdist: |error| ~ sqrt(eps)·||frame|| per cell on (near-)zero distances.
    tol = 1e-3 if dtype == torch.float32 else 1e-6
    assert bool((cost <= tol * lens * x.norm(dim=-1).max()).all())
    assert plen.tolist() == lens.tolist()
    cost, plen = dtw(x, x.clone(), lens, lens, compute_mode="donot_use_mm_for_euclid_dist")
    assert cost.tolist() == [0.0] * 4
    assert plen.tolist() == lens.tolist()


def test_dtw_ignores_padding() -> None:
    rng = np.random.default_rng(6)
    a, b, la, lb = _random_pairs(rng, 12, 10, 9, 3, False)
    ref = dtw(torch.from_numpy(a), torch.from_numpy(b), torch.from_numpy(la), torch.from_numpy(lb))
    for fill in (0.0, 1e10, float("nan")):
        pa, pb = a.copy(), b.copy()
        for p in range(len(a)):
            pa[p, la[p] :] = fill
            pb[p, lb[p] :] = fill
        out = dtw(torch.from_numpy(pa), torch.from_numpy(pb), torch.from_numpy(la), torch.from_numpy(lb))
        torch.testing.assert_close(out[0], ref[0], rtol=1e-9, atol=1e-9)
        assert out[1].tolist() == ref[1].tolist()


def test_dtw_rejects_bad_lengths() -> None:
    x = torch.zeros(2, 4, 3)
    with pytest.raises(ValueError):
        dtw(x, x, torch.tensor([4, 5]), torch.tensor([4, 4]))
    with pytest.raises(ValueError):
        dtw(x, x, torch.tensor([0, 4]), torch.tensor([4, 4]))


def test_dtw_fastdtw_large_radius_equals_exact() -> None:
    pytest.importorskip("fastdtw")
    g = torch.Generator().manual_seed(7)
    a = torch.randn(4, 16, 6, generator=g, dtype=torch.float64).cumsum(dim=1)
    b = torch.randn(4, 14, 6, generator=g, dtype=torch.float64).cumsum(dim=1)
    la, lb = torch.tensor([16, 12, 9, 15]), torch.tensor([14, 10, 14, 6])
    exact = dtw(a, b, la, lb, compute_mode="donot_use_mm_for_euclid_dist")
    approx = dtw_fastdtw(a, b, la, lb, radius=20)  # radius >= length: fastdtw runs its full DTW
    torch.testing.assert_close(approx[0], exact[0], rtol=1e-10, atol=1e-10)  # Euclidean, not fastdtw's L1
    assert approx[1].tolist() == exact[1].tolist()
    # Radius 1 is approximate: a feasible path, so never below the exact cost.
    rough = dtw_fastdtw(a, b, la, lb, radius=1)
    assert bool((rough[0] >= exact[0] - 1e-9).all())


# --------------------------------------------------------------------------------------------------
# FID (eq. 9)
# --------------------------------------------------------------------------------------------------


def test_feature_statistics_both_modes() -> None:
    f = torch.tensor([[1.0, 2.0, 3.0], [3.0, 4.0, 5.0]])
    mu, s_paper = feature_statistics(f, centered=False)
    np.testing.assert_allclose(mu, [2.0, 3.0, 4.0])
    np.testing.assert_allclose(s_paper, [[5.0, 7.0, 9.0], [7.0, 10.0, 13.0], [9.0, 13.0, 17.0]])  # fᵀf / N
    mu_c, s_std = feature_statistics(f.numpy(), centered=True)
    np.testing.assert_allclose(mu_c, mu)
    np.testing.assert_allclose(s_std, np.full((3, 3), 2.0))  # deviations ±1, divided by N - 1 = 1
    np.testing.assert_allclose(s_std, np.cov(f.numpy().T))
    assert mu.dtype == np.float64 and s_paper.dtype == np.float64


def _random_stats(rng: np.random.Generator, f: int) -> tuple[np.ndarray, np.ndarray]:
    m = rng.normal(size=(f, f))
    return rng.normal(size=f), m @ m.T / f + 0.1 * np.eye(f)


def test_frechet_distance_zero_and_symmetric() -> None:
    rng = np.random.default_rng(8)
    mu1, s1 = _random_stats(rng, 6)
    mu2, s2 = _random_stats(rng, 6)
    assert abs(frechet_distance(mu1, s1, mu1, s1)) < 1e-8
    d12, d21 = frechet_distance(mu1, s1, mu2, s2), frechet_distance(mu2, s2, mu1, s1)
    assert d12 > 0.1
    assert d12 == pytest.approx(d21, rel=1e-9)
    assert frechet_distance(torch.from_numpy(mu1), torch.from_numpy(s1), mu2, s2) == pytest.approx(
        d12, rel=1e-12
    )


@pytest.mark.filterwarnings("ignore:Matrix is singular")
def test_frechet_distance_closed_forms() -> None:
    # 1-D: (mu1 - mu2)^2 + (sigma1 - sigma2)^2 with variances sigma^2.
    assert frechet_distance(
        np.array([1.0]), np.array([[4.0]]), np.array([3.0]), np.array([[9.0]])
    ) == pytest.approx(5.0, rel=1e-12)
    # Diagonal (one of them singular, as the official GT statistics): sum of the 1-D terms.
    val = frechet_distance(np.zeros(3), np.diag([1.0, 4.0, 0.0]), np.ones(3), np.diag([4.0, 1.0, 0.0]))
    assert val == pytest.approx(3.0 + 1.0 + 1.0, abs=1e-6)


def test_feature_statistics_paper_mode_differs_on_nonzero_mean() -> None:
    rng = np.random.default_rng(9)
    gen = rng.normal(loc=2.0, size=(200, 4))
    gt = rng.normal(loc=2.5, scale=1.3, size=(300, 4))
    fid_paper = frechet_distance(*feature_statistics(gen, False), *feature_statistics(gt, False))
    fid_std = frechet_distance(*feature_statistics(gen, True), *feature_statistics(gt, True))
    assert abs(fid_paper - fid_std) > 0.1
    mu, s_paper = feature_statistics(gen, False)
    _, s_std = feature_statistics(gen, True)
    np.testing.assert_allclose(s_paper, s_std * (199 / 200) + np.outer(mu, mu), rtol=1e-10)


# --------------------------------------------------------------------------------------------------
# Diversity (eq. 10, 11)
# --------------------------------------------------------------------------------------------------


def test_diversity_hand_computed() -> None:
    k2 = torch.tensor([[[[0.0, 0.0], [0.0, 0.0]], [[3.0, 4.0], [0.0, 1.0]]]])  # (1, 2, 2, 2)
    torch.testing.assert_close(diversity(k2), torch.tensor([3.0]))  # frames 5 and 1
    # K = 3, T = 2, D = 1: frame 0 values 0, 1, 3 (pair distances 1, 3, 2); frame 1 all equal.
    k3 = torch.tensor([[[[0.0], [0.0]], [[1.0], [0.0]], [[3.0], [0.0]]]])
    torch.testing.assert_close(diversity(k3), torch.tensor([1.0]))
    k3b = torch.tensor([[[[0.0], [6.0]], [[1.0], [0.0]], [[3.0], [0.0]]]])  # frame 1 pairs 6, 6, 0
    torch.testing.assert_close(diversity(torch.cat([k3, k3b])), torch.tensor([1.0, 3.0]))


def _offset_samples(g: int, k: int, t: int) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(10)
    base = torch.zeros(g, 1, t, 3, dtype=torch.float64)
    base[..., 0] = 10.0 * torch.arange(t, dtype=torch.float64)  # large steps along dim 0
    off = torch.zeros(g, k, 1, 3, dtype=torch.float64)
    off[..., 1:] = torch.randn(g, k, 1, 2, generator=gen, dtype=torch.float64)  # offsets orthogonal to it
    return base + off, off


def test_diversity_dtw_equals_diversity_for_constant_offsets() -> None:
    samples, off = _offset_samples(2, 3, 8)
    lengths = torch.full((2, 3), 8)
    div = diversity(samples)
    torch.testing.assert_close(diversity_dtw(samples, lengths), div, rtol=1e-5, atol=1e-5)
    o = off[:, :, 0]  # (G, K, 3): the per-frame distance is the offset difference
    ref = torch.stack([(o[:, i] - o[:, j]).norm(dim=-1) for i, j in ((0, 1), (0, 2), (1, 2))], 1).mean(1)
    torch.testing.assert_close(div, ref)


def test_diversity_dtw_truncates_each_sample() -> None:
    rng = np.random.default_rng(11)
    x = rng.normal(size=(2, 3, 9, 2))
    lengths = np.array([[9, 4, 6], [2, 9, 5]])
    garbage = x.copy()
    for gi in range(2):
        for ki in range(3):
            garbage[gi, ki, lengths[gi, ki] :] = 1e6
    ref = []
    for gi in range(2):
        vals = []
        for i, j in ((0, 1), (0, 2), (1, 2)):
            c, n = _dtw_reference(x[gi, i, : lengths[gi, i]], x[gi, j, : lengths[gi, j]])
            vals.append(c / n)
        ref.append(np.mean(vals))
    out = diversity_dtw(torch.from_numpy(garbage), torch.from_numpy(lengths), chunk=2)
    np.testing.assert_allclose(out.numpy(), ref, rtol=1e-9)


def test_diversity_dtw_fastdtw_backend() -> None:
    pytest.importorskip("fastdtw")
    samples, _ = _offset_samples(2, 3, 8)
    lengths = torch.full((2, 3), 8)
    torch.testing.assert_close(
        diversity_dtw(samples, lengths, backend="fastdtw"), diversity(samples), rtol=1e-9, atol=1e-9
    )
    with pytest.raises(ValueError):
        diversity_dtw(samples, lengths, backend="numba")


# --------------------------------------------------------------------------------------------------
# ADE (eq. 12)
# --------------------------------------------------------------------------------------------------


def test_ade_hand_computed() -> None:
    samples = torch.zeros(2, 2, 4, 2)
    target = torch.zeros(2, 3, 2)
    # Row 0 (1-D in dim 0), target [0, 1, (2)] with length 2.
    target[0, :, 0] = torch.tensor([0.0, 1.0, 2.0])
    samples[0, 0, :3, 0] = torch.tensor([1.0, 3.0, 9.0])  # errors 1, 2 -> 1.5
    samples[0, 1, :3, 0] = torch.tensor([0.0, 2.0, 9.0])  # errors 0, 1 -> 0.5 (8/3 if padding were used)
    # Row 1, length 3, L2 norm: sample 0 errors 5, 0, 0 -> 5/3; sample 1 errors 1, 1, 1 -> 1.
    samples[1, 0, 0] = torch.tensor([3.0, 4.0])
    samples[1, 1, :3, 0] = 1.0
    out = ade(samples, target, torch.tensor([2, 3]))
    torch.testing.assert_close(out, torch.tensor([0.5, 1.0]))


def test_ade_dtw_hand_computed() -> None:
    samples = torch.full((1, 2, 4, 1), 50.0)
    samples[0, 0, :3, 0] = torch.tensor([0.0, 1.0, 2.0])  # vs [0, 2]: cost 1, 3 cells -> 1/3
    samples[0, 1, :2, 0] = torch.tensor([1.0, 3.0])  # vs [0, 2]: cost 2, 2 cells -> 1
    target = torch.tensor([[[0.0], [2.0], [50.0]]])
    out = ade_dtw(samples, torch.tensor([[3, 2]]), target, torch.tensor([2]))
    torch.testing.assert_close(out, torch.tensor([1.0 / 3.0]))
    out = ade_dtw(samples[:, [1]], torch.tensor([[2]]), target, torch.tensor([2]))
    torch.testing.assert_close(out, torch.tensor([1.0]))


# --------------------------------------------------------------------------------------------------
# Accuracy and aggregation
# --------------------------------------------------------------------------------------------------


def test_accuracy() -> None:
    logits = torch.tensor([[0.1, 0.9], [0.8, 0.2], [0.3, 0.7]])
    assert accuracy(logits, torch.tensor([1, 1, 1])) == pytest.approx(2 / 3)
    assert accuracy(logits, torch.tensor([1, 0, 1])) == 1.0


def test_stats_helpers() -> None:
    m, s = mean_std([1.0, 2.0, 3.0])
    assert m == 2.0 and s == pytest.approx(math.sqrt(2.0 / 3.0))
    assert mean_std(np.array([1.0, 2.0, 3.0]), ddof=1)[1] == pytest.approx(1.0)
    assert mean_std([4.0]) == (4.0, 0.0)
    assert ci95([1.0, 2.0, 3.0]) == pytest.approx(1.96 / math.sqrt(3.0))
    assert ci95([5.0]) == 0.0
    assert format_mean_std(92.61, 0.58, 1) == "92.6 $\\pm$ 0.6"
    assert format_mean_std(1.0, 0.25, 3) == "1.000 $\\pm$ 0.250"


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dtw_numba_and_torch_wavefront_agree(dtype: torch.dtype) -> None:
    g = torch.Generator().manual_seed(7)
    a = torch.randn(40, 30, 5, generator=g, dtype=dtype).cumsum(1)
    b = torch.randn(40, 25, 5, generator=g, dtype=dtype).cumsum(1)
    la = torch.randint(1, 31, (40,), generator=g)
    lb = torch.randint(1, 26, (40,), generator=g)
    c1, p1 = dtw(a, b, la, lb, impl="numba")
    c2, p2 = dtw(a, b, la, lb, impl="torch")
    torch.testing.assert_close(c1, c2)
    assert torch.equal(p1, p2)
    for i in range(0, 40, 7):  # and both equal the brute-force programme
        bc, bl = _dtw_reference(a[i, : la[i]].double().numpy(), b[i, : lb[i]].double().numpy())
        assert float(c1[i]) == pytest.approx(bc, rel=1e-4) and int(p1[i]) == bl
    with pytest.raises(ValueError, match="impl"):
        dtw(a, b, la, lb, impl="cuda")


def test_frechet_distance_of_rank_deficient_statistics_is_the_official_computation_silently() -> None:
    """Fewer features than dimensions: the product is singular; the distance is what the official code computes
    (scipy's sqrtm of the product, no offset while the root is finite), and no warning reaches the caller."""
    import warnings

    import scipy.linalg

    gen = np.random.default_rng(0)
    f1, f2 = gen.random((5, 12)), gen.random((7, 12))  # rank 5 and 7 < 12
    (mu1, s1), (mu2, s2) = feature_statistics(f1, False), feature_statistics(f2, False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        root = scipy.linalg.sqrtm(s1 @ s2)
    assert np.isfinite(root).all()
    want = float((mu1 - mu2) @ (mu1 - mu2) + np.trace(s1) + np.trace(s2) - 2 * np.trace(np.real(root)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning fails the test
        got = frechet_distance(mu1, s1, mu2, s2)
    assert got == pytest.approx(want, rel=1e-12)
