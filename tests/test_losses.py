"""Tests for wat.losses: every term against hand-computed values on tiny tensors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.fft
import torch

from wat.losses import (
    dct_matrix,
    dct_smoothness,
    kl_gaussians,
    last_frame_smoothness,
    reconstruction,
    weighted_sum,
)

F64 = torch.float64


def t(x) -> torch.Tensor:
    return torch.tensor(x, dtype=F64)


# --------------------------------------------------------------------------------------------- dct_matrix


def test_dct_matrix_n2_by_hand():
    # n = 2: w_0 = sqrt(1/2), w_1 = sqrt(2/2) = 1.
    # D[0] = [sqrt(1/2), sqrt(1/2)];  D[1] = [cos(pi/4), cos(3pi/4)] = [sqrt(1/2), -sqrt(1/2)].
    s = math.sqrt(0.5)
    expected = t([[s, s], [s, -s]])
    torch.testing.assert_close(dct_matrix(2), expected, rtol=0, atol=1e-15)
    torch.testing.assert_close(dct_matrix(1), t([[1.0]]), rtol=0, atol=0)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 20])
def test_dct_matrix_orthonormal_and_matches_scipy(n):
    d = dct_matrix(n)
    assert d.shape == (n, n) and d.dtype == F64
    torch.testing.assert_close(d @ d.T, torch.eye(n, dtype=F64), rtol=0, atol=1e-12)
    torch.testing.assert_close(d.T @ d, torch.eye(n, dtype=F64), rtol=0, atol=1e-12)
    ref = scipy.fft.dct(np.eye(n), type=2, norm="ortho", axis=0)
    np.testing.assert_allclose(d.numpy(), ref, rtol=0, atol=1e-12)


def test_dct_matrix_dtype_and_bad_n():
    assert dct_matrix(4, dtype=torch.float32).dtype == torch.float32
    with pytest.raises(ValueError, match="n >= 1"):
        dct_matrix(0)


# ----------------------------------------------------------------------------------------- reconstruction


def _rec_case():
    # B=2, H=3, D=2, pred = 0 so the per-frame squared error is ||target||^2.
    # row 0 frames: [1,0] -> 1, [0,2] -> 4, [3,4] -> 25; mask [1,1,0]
    # row 1 frames: [1,1] -> 2, [2,0] -> 4, [0,0] -> 0;  mask [1,0,0]
    target = t([[[1, 0], [0, 2], [3, 4]], [[1, 1], [2, 0], [0, 0]]])
    pred = torch.zeros_like(target)
    mask = t([[1, 1, 0], [1, 0, 0]])
    return pred, target, mask


def test_reconstruction_pooled_by_hand():
    pred, target, mask = _rec_case()
    # pooled: (1 + 4 + 2) / (2 + 1) = 7/3
    out = reconstruction(pred, target, mask, "pooled")
    assert out.shape == ()
    assert out.item() == pytest.approx(7.0 / 3.0, abs=1e-12)


def test_reconstruction_per_sequence_by_hand():
    pred, target, mask = _rec_case()
    # per sequence: row 0 (1 + 4)/2 = 2.5, row 1 2/1 = 2 -> mean 2.25 (differs from pooled 7/3
    # because the rows have different mask counts).
    out = reconstruction(pred, target, mask, "per_sequence")
    assert out.item() == pytest.approx(2.25, abs=1e-12)
    assert out.item() != pytest.approx(reconstruction(pred, target, mask, "pooled").item())


def test_reconstruction_pooled_equals_per_sequence_with_equal_counts(paper_loss):
    g = torch.Generator().manual_seed(0)
    pred = torch.randn(3, 5, 4, generator=g, dtype=F64)
    target = torch.randn(3, 5, 4, generator=g, dtype=F64)
    mask = t([[1, 1, 0, 0, 1], [0, 1, 1, 1, 0], [1, 0, 1, 0, 1]])  # 3 valid frames per row
    torch.testing.assert_close(
        reconstruction(pred, target, mask, "pooled"), reconstruction(pred, target, mask, "per_sequence")
    )
    # and both equal the masked mean written out (every row has 3 valid frames: one mean over 9 frames)
    err = ((pred - target) ** 2).sum(-1).numpy()
    ref = err[mask.numpy() == 1].mean()
    for red in ("pooled", "per_sequence"):
        assert reconstruction(pred, target, mask, red).item() == pytest.approx(ref, rel=1e-12)
        assert paper_loss.reconstruction(pred, target, mask, red) == pytest.approx(ref, rel=1e-12)


@pytest.mark.parametrize("reduction", ["pooled", "per_sequence"])
def test_reconstruction_matches_the_reference_on_unequal_counts(reduction, paper_loss):
    g = torch.Generator().manual_seed(7)
    pred = torch.randn(4, 6, 3, generator=g, dtype=F64)
    target = torch.randn(4, 6, 3, generator=g, dtype=F64)
    mask = t([[1, 1, 1, 1, 1, 0], [0, 1, 0, 0, 0, 0], [0, 0, 1, 1, 1, 1], [0, 0, 0, 0, 0, 0]])
    ref = paper_loss.reconstruction(pred, target, mask, reduction)
    assert reconstruction(pred, target, mask, reduction).item() == pytest.approx(ref, rel=1e-12)


def test_reconstruction_nonzero_pred_by_hand():
    # B=1, H=2, D=2: pred [[1,1],[0,0]], target [[0,3],[1,1]] -> errors 1+4=5, 1+1=2; mask [1,1]
    # pooled = per_sequence = 7/2
    pred, target, mask = t([[[1, 1], [0, 0]]]), t([[[0, 3], [1, 1]]]), t([[1, 1]])
    for red in ("pooled", "per_sequence"):
        assert reconstruction(pred, target, mask, red).item() == pytest.approx(3.5, abs=1e-12)


@pytest.mark.parametrize("reduction", ["pooled", "per_sequence"])
def test_reconstruction_masked_frames_ignored(reduction):
    pred, target, mask = _rec_case()
    ref = reconstruction(pred, target, mask, reduction)
    pred2, target2 = pred.clone(), target.clone()
    target2[0, 2] = 1e3  # masked frame
    pred2[1, 1:] = -7.0  # masked frames
    target2[1, 2] = 42.0
    torch.testing.assert_close(reconstruction(pred2, target2, mask, reduction), ref, rtol=0, atol=0)
    assert ref.item() == pytest.approx({"pooled": 7.0 / 3.0, "per_sequence": 2.25}[reduction], abs=1e-12)


def test_reconstruction_all_zero_mask_row():
    pred, target, mask = _rec_case()
    mask[1] = 0.0
    pred = pred.clone().requires_grad_(True)
    # per sequence: row 0 = 2.5, row 1 = 0 (no valid frame) -> mean 1.25; pooled = 5/2 = 2.5
    out = reconstruction(pred, target, mask, "per_sequence")
    assert out.item() == pytest.approx(1.25, abs=1e-12)
    out.backward()
    assert torch.isfinite(pred.grad).all()
    assert torch.all(pred.grad[1] == 0)
    assert reconstruction(pred, target, mask, "pooled").item() == pytest.approx(2.5, abs=1e-12)
    # a fully-masked batch gives 0, not NaN
    zero = reconstruction(pred, target, torch.zeros_like(mask), "per_sequence")
    assert zero.item() == 0.0
    assert reconstruction(pred, target, torch.zeros_like(mask), "pooled").item() == 0.0


def test_reconstruction_bool_mask_and_float32():
    pred, target, mask = _rec_case()
    out = reconstruction(pred.float(), target.float(), mask.bool(), "pooled")
    assert out.dtype == torch.float32
    assert out.item() == pytest.approx(7.0 / 3.0, rel=1e-6)


def test_reconstruction_errors():
    pred, target, mask = _rec_case()
    with pytest.raises(ValueError, match="pooled.*per_sequence"):
        reconstruction(pred, target, mask, "mean")
    with pytest.raises(ValueError, match="mask"):
        reconstruction(pred, target, mask[:, :2], "pooled")
    with pytest.raises(ValueError, match="target"):
        reconstruction(pred, target[:, :2], mask, "pooled")


# ----------------------------------------------------------------------------------------- dct_smoothness


def _junction_case():
    # L = 1, M = 1: Z = [x_N, yhat_1]; projecting on the constant basis gives the mean of the two frames,
    # so both residuals are +-(yhat_1 - x_N)/2.
    # row 0: x_N = [0,0], yhat_1 = [2,0] -> mean [1,0], residual norms 1, 1 (squared 1, 1)
    # row 1: x_N = [0,0], yhat_1 = [6,8] -> mean [3,4], residual norms 5, 5 (squared 25, 25)
    # earlier history frames / later predicted frames are junk and must not matter.
    history = t([[[9, -9], [0, 0]], [[5, 5], [0, 0]]])  # (B=2, N=2, D=2)
    pred = t([[[2, 0], [7, 7], [1, 2]], [[6, 8], [-3, 3], [4, 4]]])  # (B=2, H=3, D=2)
    return history, pred


def test_dct_smoothness_by_hand():
    history, pred = _junction_case()
    # squared: (1 + 1 + 25 + 25) / 4 = 13;  non-squared: (1 + 1 + 5 + 5) / 4 = 3
    sq = dct_smoothness(history, pred, length=1, n_basis=1, squared=True)
    nsq = dct_smoothness(history, pred, length=1, n_basis=1, squared=False)
    assert sq.shape == () and nsq.shape == ()
    assert sq.item() == pytest.approx(13.0, abs=1e-12)
    assert nsq.item() == pytest.approx(3.0, abs=1e-12)


def test_dct_smoothness_squared_is_square_when_norms_equal():
    # single row of the case above: every residual norm is 5 -> squared = 25 = 5^2
    history, pred = _junction_case()
    sq = dct_smoothness(history[1:], pred[1:], length=1, n_basis=1, squared=True)
    nsq = dct_smoothness(history[1:], pred[1:], length=1, n_basis=1, squared=False)
    assert sq.item() == pytest.approx(nsq.item() ** 2, abs=1e-12)
    assert nsq.item() == pytest.approx(5.0, abs=1e-12)


def test_dct_smoothness_matches_scipy_and_uses_only_the_window(paper_loss):
    g = torch.Generator().manual_seed(1)
    history = torch.randn(3, 12, 4, generator=g, dtype=F64)
    pred = torch.randn(3, 15, 4, generator=g, dtype=F64)
    L, M = 10, 5
    # independent reference: truncate the orthonormal DCT-II of Z with scipy and invert
    ref_sq, ref_nsq = (paper_loss.smoothness(history, pred, L, M, squared) for squared in (True, False))
    sq = dct_smoothness(history, pred, length=L, n_basis=M, squared=True)
    nsq = dct_smoothness(history, pred, length=L, n_basis=M, squared=False)
    assert sq.item() == pytest.approx(ref_sq, rel=1e-10)
    assert nsq.item() == pytest.approx(ref_nsq, rel=1e-10)
    # frames outside the 2L window do not matter
    h2, p2 = history.clone(), pred.clone()
    h2[:, : 12 - L] = 100.0
    p2[:, L:] = -100.0
    torch.testing.assert_close(dct_smoothness(h2, p2, length=L, n_basis=M, squared=True), sq)


def test_dct_smoothness_zero_on_low_frequency_signal():
    L, M, D = 4, 3, 2
    g = torch.Generator().manual_seed(2)
    # Z is exactly a combination of the first M DCT bases over the 2L window
    coeffs = torch.randn(2, M, D, generator=g, dtype=F64)
    z = dct_matrix(2 * L)[:M].T @ coeffs  # (B, 2L, D)
    history = torch.cat([torch.randn(2, 3, D, generator=g, dtype=F64), z[:, :L]], dim=1)  # N = 7
    pred = torch.cat([z[:, L:], torch.randn(2, 2, D, generator=g, dtype=F64)], dim=1)  # H = 6
    for squared in (True, False):
        assert dct_smoothness(history, pred, length=L, n_basis=M, squared=squared).item() <= 1e-10
    # a constant signal across the junction, M = 1
    const = torch.full((2, 5, D), 3.7, dtype=F64)
    for squared in (True, False):
        assert dct_smoothness(const, const, length=5, n_basis=1, squared=squared).item() <= 1e-10
    # M = 2L keeps every basis: projection is the identity
    history, pred = _junction_case()
    assert dct_smoothness(history, pred, length=1, n_basis=2, squared=False).item() <= 1e-10


def test_dct_smoothness_positive_on_jump(paper_loss):
    history = torch.zeros(2, 6, 3, dtype=F64)
    pred = torch.ones(2, 5, 3, dtype=F64)
    for squared in (True, False):
        out = dct_smoothness(history, pred, length=4, n_basis=2, squared=squared)
        assert out.item() > 1e-2
        assert out.item() == pytest.approx(paper_loss.smoothness(history, pred, 4, 2, squared), rel=1e-10)
    # more bases fit the step better
    a = dct_smoothness(history, pred, length=4, n_basis=2, squared=True)
    b = dct_smoothness(history, pred, length=4, n_basis=6, squared=True)
    assert b.item() < a.item()


def test_dct_smoothness_gradient_finite_at_zero_residual():
    history = torch.zeros(2, 4, 3, dtype=F64, requires_grad=True)
    pred = torch.zeros(2, 4, 3, dtype=F64, requires_grad=True)  # Z = Z~ = 0 exactly
    out = dct_smoothness(history, pred, length=3, n_basis=2, squared=False)
    assert out.item() == 0.0
    out.backward()
    assert torch.isfinite(history.grad).all() and torch.isfinite(pred.grad).all()
    # and the usual gradient elsewhere: matches autograd of the plain norm
    g = torch.Generator().manual_seed(3)
    h = torch.randn(2, 4, 3, generator=g, dtype=F64, requires_grad=True)
    p = torch.randn(2, 4, 3, generator=g, dtype=F64, requires_grad=True)
    torch.autograd.gradcheck(lambda a, b: dct_smoothness(a, b, length=3, n_basis=2, squared=False), (h, p))


def test_dct_smoothness_float32(paper_loss):
    g = torch.Generator().manual_seed(4)
    history = torch.randn(2, 10, 5, generator=g)
    pred = torch.randn(2, 12, 5, generator=g)
    for squared in (True, False):
        out32 = dct_smoothness(history, pred, length=10, n_basis=5, squared=squared)
        out64 = dct_smoothness(history.double(), pred.double(), length=10, n_basis=5, squared=squared)
        assert out32.dtype == torch.float32
        assert out32.item() == pytest.approx(out64.item(), rel=1e-5)
        ref = paper_loss.smoothness(history, pred, 10, 5, squared)  # scipy, float64
        assert out64.item() == pytest.approx(ref, rel=1e-10) and out32.item() == pytest.approx(ref, rel=1e-5)


@pytest.mark.parametrize(
    ("length", "n_basis", "match"),
    [(5, 2, "L=5"), (4, 2, "L=4"), (0, 1, "L=0"), (2, 0, "M=0"), (2, 5, "M=5")],
)
def test_dct_smoothness_validation(length, n_basis, match):
    history = torch.zeros(1, 4, 2, dtype=F64)  # N = 4
    pred = torch.zeros(1, 3, 2, dtype=F64)  # H = 3
    with pytest.raises(ValueError, match=match):
        dct_smoothness(history, pred, length=length, n_basis=n_basis, squared=True)


# ---------------------------------------------------------------------------------- last_frame_smoothness


def test_last_frame_smoothness_matches_the_reference(paper_loss):
    g = torch.Generator().manual_seed(8)
    history = torch.randn(5, 4, 3, generator=g, dtype=F64)
    pred = torch.randn(5, 6, 3, generator=g, dtype=F64)
    assert last_frame_smoothness(history, pred).item() == pytest.approx(paper_loss.last_frame(history, pred),
                                                                        rel=1e-12)


def test_last_frame_smoothness_by_hand():
    # row 0: x_N = [1,2], yhat_1 = [4,6] -> ||(3,4)|| = 5;  row 1: x_N = [0,0], yhat_1 = [0,1] -> 1
    # mean = 3 (not squared: a squared version would give (25 + 1)/2 = 13)
    history = t([[[50, 50], [1, 2]], [[-9, 9], [0, 0]]])
    pred = t([[[4, 6], [100, 0]], [[0, 1], [7, 7]]])
    out = last_frame_smoothness(history, pred)
    assert out.shape == ()
    assert out.item() == pytest.approx(3.0, abs=1e-12)


def test_last_frame_smoothness_gradient_finite_when_equal():
    history = t([[[1, 2], [3, 4]]])
    pred = t([[[3, 4], [0, 0]]]).requires_grad_(True)
    out = last_frame_smoothness(history, pred)
    assert out.item() == 0.0
    out.backward()
    assert torch.isfinite(pred.grad).all()


# ------------------------------------------------------------------------------------------- kl_gaussians


def test_kl_zero_for_equal():
    g = torch.Generator().manual_seed(5)
    mu = torch.randn(4, 8, generator=g, dtype=F64)
    lv = torch.randn(4, 8, generator=g, dtype=F64)
    out = kl_gaussians(mu, lv, mu.clone(), lv.clone())
    assert out.shape == (4,)
    torch.testing.assert_close(out, torch.zeros(4, dtype=F64), rtol=0, atol=1e-12)


def test_kl_closed_form_1d():
    # KL(N(0,1) || N(1,4)) = log(2/1) + (1 + (0-1)^2) / (2*4) - 1/2 = log 2 - 1/4
    # KL(N(2,9) || N(0,1)) = log(1/3) + (9 + 4) / 2 - 1/2 = 6 - log 3
    mu_q, lv_q = t([[0.0], [2.0]]), t([[0.0], [math.log(9.0)]])
    mu_p, lv_p = t([[1.0], [0.0]]), t([[math.log(4.0)], [0.0]])
    out = kl_gaussians(mu_q, lv_q, mu_p, lv_p)
    torch.testing.assert_close(out, t([math.log(2.0) - 0.25, 6.0 - math.log(3.0)]), rtol=0, atol=1e-12)
    # summed over latent dims: the two 1-D cases as one 2-D row
    out2 = kl_gaussians(mu_q.T, lv_q.T, mu_p.T, lv_p.T)
    assert out2.shape == (1,)
    assert out2.item() == pytest.approx(math.log(2.0) - 0.25 + 6.0 - math.log(3.0), abs=1e-12)


def test_kl_matches_torch_distributions_and_nonnegative(paper_loss):
    g = torch.Generator().manual_seed(6)
    mu_q, mu_p = (torch.randn(16, 6, generator=g, dtype=F64) for _ in range(2))
    lv_q, lv_p = (2.0 * torch.randn(16, 6, generator=g, dtype=F64) for _ in range(2))
    out = kl_gaussians(mu_q, lv_q, mu_p, lv_p)
    q = torch.distributions.Independent(torch.distributions.Normal(mu_q, (0.5 * lv_q).exp()), 1)
    p = torch.distributions.Independent(torch.distributions.Normal(mu_p, (0.5 * lv_p).exp()), 1)
    torch.testing.assert_close(out, torch.distributions.kl_divergence(q, p), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(out.numpy(), paper_loss.kl(mu_q, lv_q, mu_p, lv_p), rtol=1e-10, atol=1e-12)
    assert (out >= 0).all()


def test_kl_shape_mismatch():
    a = torch.zeros(2, 3, dtype=F64)
    with pytest.raises(ValueError, match="nz"):
        kl_gaussians(a, a, a, torch.zeros(2, 4, dtype=F64))


# ------------------------------------------------------------------------------------------- weighted_sum


def test_weighted_sum_value_and_grad():
    x = torch.tensor(2.0, dtype=F64, requires_grad=True)
    terms = {"rec": x, "smooth": t(3.0), "last": t(0.5), "kl": t(4.0)}
    weights = {"rec": 100.0, "smooth": 100.0, "last": 20.0, "kl": 1.0}
    # 100*2 + 100*3 + 20*0.5 + 1*4 = 200 + 300 + 10 + 4 = 514
    out = weighted_sum(terms, weights)
    assert out.item() == pytest.approx(514.0, abs=1e-12)
    out.backward()
    assert x.grad.item() == pytest.approx(100.0)


def test_weighted_sum_key_mismatch():
    terms = {"rec": t(1.0), "smooth": t(1.0), "last": t(1.0), "kl": t(1.0)}
    with pytest.raises(ValueError, match="kl"):
        weighted_sum(terms, {"rec": 1.0, "smooth": 1.0, "last": 1.0})
    with pytest.raises(ValueError, match="beta"):
        weighted_sum(terms, {"rec": 1.0, "smooth": 1.0, "last": 1.0, "kl": 1.0, "beta": 0.01})
    with pytest.raises(ValueError):
        weighted_sum({}, {})
