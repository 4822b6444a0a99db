"""Tests of the WAT CVAE and its RNN / Transformer backbones (tiny shapes, CPU, a few seconds)."""

from __future__ import annotations

import gc
import math

import pytest
import torch
from torch import Tensor, nn
from torch.nn import functional as F

from wat.models.backbones import RNNBackbone, TransformerBackbone
from wat.models.backbones.rnn_fused import Workspace, _DecoderRecurrence, _PackedGRU
from wat.models.backbones.transformer import decoder_attention_mask
from wat.models.cvae import WAT
from wat.types import MotionBatch

B, N, H, D, A = 6, 5, 12, 7, 3
WEIGHTS = {"rec": 100.0, "smooth": 100.0, "last": 100.0, "kl": 1.0}
SETTINGS = {"smooth_length": 3, "smooth_basis": 2, "smooth_squared": False, "rec_reduction": "pooled"}
"""The loss settings of ``make_wat`` (the official ones but for a shorter junction window)."""
F64 = torch.float64

pytestmark = pytest.mark.usefixtures("single_thread")


def make_rnn(nz: int = 4, use_bn: bool = True, kernel: str = "fused") -> RNNBackbone:
    return RNNBackbone(n_features=D, n_action=A, nz=nz, nh_rnn=8, nh_mlp=[10, 6], use_bn=use_bn, kernel=kernel)


def make_transformer(dropout: float = 0.0) -> TransformerBackbone:
    return TransformerBackbone(
        n_features=D, n_action=A, nz=8, d_model=8, n_head=2, n_layer=2, d_ff=16, dropout=dropout, max_len=64
    )


def make_wat(backbone: nn.Module, weights: dict[str, float] = WEIGHTS, **settings: object) -> WAT:
    return WAT(backbone=backbone, weights=weights, **{**SETTINGS, **settings})


def make_batch(seed: int = 0, dtype: torch.dtype = torch.float32) -> MotionBatch:
    """Smooth random walks; odd rows carry a pseudo-transition (T0 > 0 unsupervised filler frames)."""
    g = torch.Generator().manual_seed(seed)
    walk = torch.randn(B, 1, D, generator=g) * 0.3 + torch.cumsum(
        torch.randn(B, N + H, D, generator=g) * 0.05, 1
    )
    end = torch.randint(4, H - 3, (B,), generator=g)
    t0 = torch.where(
        torch.arange(B) % 2 == 1, torch.randint(1, 3, (B,), generator=g), torch.zeros(B, dtype=torch.long)
    )
    t = torch.arange(H).unsqueeze(0)  # (1, H)
    mask = ((t >= t0.unsqueeze(1)) & (t <= end.unsqueeze(1) + 2)).float()  # (B, H): T real + P=2 padding
    return MotionBatch(
        history=walk[:, :N].to(dtype),
        future=walk[:, N:].to(dtype),
        mask=mask.to(dtype),
        end_index=end,
        t0=t0,
        action=torch.randint(0, A, (B,), generator=g),
        history_action=torch.randint(0, A, (B,), generator=g),
    )


BACKBONES = {"rnn": make_rnn, "transformer": make_transformer}


def paper_terms(model: WAT, batch: MotionBatch, paper_loss, generator: torch.Generator | None,
                settings: dict[str, object] = SETTINGS) -> dict[str, float]:
    """The four WAT terms from the backbone's networks and the test's own equations (``paper_loss``).

    ``z`` is the reparameterised posterior draw ``mu + eps * exp(logvar / 2)`` with ``eps`` the first draw of
    ``generator`` (training), or the posterior mean when ``generator`` is None (validation); it is decoded to
    the whole padded horizon and scored against the masked future; the KL is against the learned prior.
    ``settings`` are those the test built the model with, not read back from the model.
    """
    bb = model.backbone
    with torch.no_grad():
        mu, logvar = bb.posterior(batch.history, batch.future, batch.end_index, batch.mask, batch.action)
        z = mu
        if generator is not None:
            z = mu + torch.randn(mu.shape, generator=generator, dtype=mu.dtype) * torch.exp(0.5 * logvar)
        pred = bb.decode(batch.history, batch.action, z, horizon=batch.future.shape[1])
        mu_p, logvar_p = bb.prior(batch.history, batch.action)
    return {
        "rec": paper_loss.reconstruction(pred, batch.future, batch.mask, settings["rec_reduction"]),
        "smooth": paper_loss.smoothness(batch.history, pred, settings["smooth_length"], settings["smooth_basis"],
                                        settings["smooth_squared"]),
        "last": paper_loss.last_frame(batch.history, pred),
        "kl": float(paper_loss.kl(mu, logvar, mu_p, logvar_p).mean()),
    }


def assert_terms(got: dict[str, Tensor], want: dict[str, float], rel: float) -> None:
    assert set(got) == set(want)
    for k, v in want.items():
        assert float(got[k]) == pytest.approx(v, rel=rel, abs=rel), k


# ----------------------------------------------------------------------------------------------- WAT API
@pytest.mark.parametrize("name", sorted(BACKBONES))
def test_loss_and_sample_shapes(name: str, paper_loss) -> None:
    model = make_wat(BACKBONES[name]())
    batch = make_batch()
    total, terms = model.loss(batch, torch.Generator().manual_seed(0))
    assert total.ndim == 0 and torch.isfinite(total)
    assert set(terms) == {"rec", "smooth", "last", "kl"}
    assert all(v.ndim == 0 and not v.requires_grad for v in terms.values())
    expected = sum(WEIGHTS[k] * terms[k] for k in terms)
    torch.testing.assert_close(total.detach(), expected)
    # ... and that is the weighted objective of terms the test computes itself (not the model's own terms)
    want = paper_terms(model, batch, paper_loss, torch.Generator().manual_seed(0))
    assert_terms(terms, want, rel=1e-5)
    assert float(total.detach()) == pytest.approx(sum(WEIGHTS[k] * want[k] for k in WEIGHTS), rel=1e-5)
    samples = model.sample(batch.history, batch.action, 3, 9, torch.Generator().manual_seed(1))
    assert samples.shape == (B, 3, 9, D)
    pred, rec_terms = model.reconstruct(batch)
    assert pred.shape == (B, H, D) and set(rec_terms) == set(terms)
    assert_terms(rec_terms, paper_terms(model, batch, paper_loss, None), rel=1e-5)  # z = posterior mean


@pytest.mark.parametrize("name", sorted(BACKBONES))
@pytest.mark.parametrize(("reduction", "squared"), [("pooled", False), ("per_sequence", True)])
def test_loss_is_the_weighted_paper_objective_float64(name: str, reduction: str, squared: bool, paper_loss) -> None:
    """Eq. 6 (+ the official last-frame term) with the test's own terms, both reductions and norms, float64."""
    weights = {"rec": 2.0, "smooth": 3.0, "last": 5.0, "kl": 7.0}  # distinct: a swapped weight shows
    settings = {**SETTINGS, "rec_reduction": reduction, "smooth_squared": squared}
    model = make_wat(BACKBONES[name](), weights, **settings).double()
    batch = make_batch(dtype=F64)
    total, terms = model.loss(batch, torch.Generator().manual_seed(3))
    want = paper_terms(model, batch, paper_loss, torch.Generator().manual_seed(3), settings)
    assert_terms(terms, want, rel=1e-10)
    assert float(total.detach()) == pytest.approx(sum(weights[k] * want[k] for k in weights), rel=1e-10)


class _FixedBackbone(nn.Module):
    """Posterior, prior and decoder with fixed outputs (the decoder ignores ``z``): B = 2, N = 2, H = 3, D = 2.

    Row 0: x_N = (0, 0), prediction (2, 0), (7, 7), (1, 2); q = N(0, 1), p = N(1, 4).
    Row 1: x_N = (0, 0), prediction (6, 8), (-3, 3), (4, 4); q = N(2, 9), p = N(0, 1).
    """

    nz = 1

    def __init__(self) -> None:
        super().__init__()
        self.gain = nn.Parameter(torch.ones((), dtype=F64))  # something for the loss to depend on

    def posterior(self, history: Tensor, future: Tensor, end_index: Tensor, mask: Tensor, action: Tensor
                  ) -> tuple[Tensor, Tensor]:
        return self.gain * torch.tensor([[0.0], [2.0]], dtype=F64), torch.tensor([[0.0], [math.log(9.0)]], dtype=F64)

    def prior(self, history: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        return torch.tensor([[1.0], [0.0]], dtype=F64), torch.tensor([[math.log(4.0)], [0.0]], dtype=F64)

    def decode(self, history: Tensor, action: Tensor, z: Tensor, horizon: int) -> Tensor:
        pred = torch.tensor([[[2, 0], [7, 7], [1, 2]], [[6, 8], [-3, 3], [4, 4]]], dtype=F64)
        return self.gain * pred[:, :horizon] + 0.0 * z.unsqueeze(-1)


# rec: per-frame squared errors against a zero future 4, 98 (row 0, mask 1 1 0) and 100 (row 1, mask 1 0 0):
#   pooled (4 + 98 + 100) / 3, per sequence ((4 + 98) / 2 + 100) / 2 = 75.5
# smooth (L = 1, M = 1): the constant basis keeps the mean of x_N and yhat_1, residual norms 1, 1 and 5, 5:
#   not squared 3, squared (1 + 1 + 25 + 25) / 4 = 13;  last: (||(2, 0)|| + ||(6, 8)||) / 2 = 6
# kl: KL(N(0,1) || N(1,4)) = log 2 - 1/4, KL(N(2,9) || N(0,1)) = 6 - log 3, mean over the rows
_KL = (math.log(2.0) - 0.25 + 6.0 - math.log(3.0)) / 2


@pytest.mark.parametrize(("reduction", "squared", "want"), [
    ("pooled", False, {"rec": 202.0 / 3.0, "smooth": 3.0, "last": 6.0, "kl": _KL}),
    ("per_sequence", True, {"rec": 75.5, "smooth": 13.0, "last": 6.0, "kl": _KL}),
])
def test_wat_objective_by_hand(reduction: str, squared: bool, want: dict[str, float]) -> None:
    weights = {"rec": 2.0, "smooth": 3.0, "last": 5.0, "kl": 7.0}
    model = make_wat(_FixedBackbone(), weights, smooth_length=1, smooth_basis=1, smooth_squared=squared,
                     rec_reduction=reduction)
    history = torch.tensor([[[9, -9], [0, 0]], [[5, 5], [0, 0]]], dtype=F64)  # only x_N enters (L = 1)
    batch = MotionBatch(history=history, future=torch.zeros(2, 3, 2, dtype=F64),
                        mask=torch.tensor([[1, 1, 0], [1, 0, 0]], dtype=F64), end_index=torch.tensor([1, 0]),
                        t0=torch.zeros(2, dtype=torch.long), action=torch.tensor([0, 1]),
                        history_action=torch.tensor([0, 1]))
    total, terms = model.loss(batch, torch.Generator().manual_seed(0))
    assert {k: float(v) for k, v in terms.items()} == pytest.approx(want, rel=1e-12)
    assert float(total.detach()) == pytest.approx(sum(weights[k] * want[k] for k in want), rel=1e-12)
    total.backward()
    assert model.backbone.gain.grad is not None and torch.isfinite(model.backbone.gain.grad)


@pytest.mark.parametrize("name", sorted(BACKBONES))
def test_determinism_under_generator(name: str) -> None:
    torch.manual_seed(123)  # only the weights; all model noise must come from the passed generator
    model = make_wat(BACKBONES[name]())
    batch = make_batch()
    l1, _ = model.loss(batch, torch.Generator().manual_seed(7))
    l2, _ = model.loss(batch, torch.Generator().manual_seed(7))
    assert torch.equal(l1, l2)
    s1 = model.sample(batch.history, batch.action, 4, 6, torch.Generator().manual_seed(3))
    s2 = model.sample(batch.history, batch.action, 4, 6, torch.Generator().manual_seed(3))
    s3 = model.sample(batch.history, batch.action, 4, 6, torch.Generator().manual_seed(4))
    assert torch.equal(s1, s2)
    assert not torch.allclose(s1, s3)
    assert not torch.allclose(s1[:, 0], s1[:, 1])  # the K samples of a row differ


def test_sample_row_major_order_and_prior_noise() -> None:
    model = make_wat(make_rnn()).eval()
    batch = make_batch()
    k, horizon = 3, 5
    got = model.sample(batch.history, batch.action, k, horizon, torch.Generator().manual_seed(5))
    mu, logvar = model.backbone.prior(batch.history, batch.action)
    eps = torch.randn((B * k, mu.shape[1]), generator=torch.Generator().manual_seed(5))
    z = mu.repeat_interleave(k, 0) + eps * torch.exp(0.5 * logvar.repeat_interleave(k, 0))
    ref = model.backbone.decode(
        batch.history.repeat_interleave(k, 0), batch.action.repeat_interleave(k, 0), z, horizon
    )
    torch.testing.assert_close(got, ref.reshape(B, k, horizon, D))


@pytest.mark.parametrize(("weights", "settings", "match"), [
    ({"rec": 1.0, "last": 1.0, "kl": 1.0}, {}, "smooth"),
    ({**WEIGHTS, "extra": 1.0}, {}, "extra"),
    (WEIGHTS, {"rec_reduction": "mean"}, "rec_reduction"),
])
def test_weight_keys_are_validated(weights: dict[str, float], settings: dict[str, str], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make_wat(make_rnn(), weights, **settings)


@pytest.mark.parametrize("name", sorted(BACKBONES))
def test_decoder_depends_on_z(name: str) -> None:
    backbone = BACKBONES[name]().eval()
    batch = make_batch()
    z = torch.randn(B, backbone.nz)
    y1 = backbone.decode(batch.history, batch.action, z, H)
    y2 = backbone.decode(batch.history, batch.action, z + 0.5, H)
    assert y1.shape == (B, H, D)
    assert not torch.allclose(y1, y2)


@pytest.mark.parametrize("name", sorted(BACKBONES))
def test_training_reduces_loss(name: str) -> None:
    torch.manual_seed(0)
    model = make_wat(BACKBONES[name]())
    batch = make_batch(seed=1)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)

    def evaluate() -> float:
        with torch.no_grad():
            return float(model.loss(batch, torch.Generator().manual_seed(99))[0])

    before = evaluate()
    gen = torch.Generator().manual_seed(0)
    for _ in range(30):
        loss, _ = model.loss(batch, gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = evaluate()
    assert after < 0.9 * before


@pytest.mark.parametrize("name", sorted(BACKBONES))
def test_float64(name: str) -> None:
    model = make_wat(BACKBONES[name]()).double()
    batch = make_batch(dtype=torch.float64)
    total, _ = model.loss(batch, torch.Generator().manual_seed(0))
    assert total.dtype == torch.float64 and torch.isfinite(total)
    total.backward()
    assert all(p.grad is None or p.grad.dtype == torch.float64 for p in model.parameters())
    samples = model.sample(batch.history, batch.action, 2, 4, torch.Generator().manual_seed(0))
    assert samples.dtype == torch.float64


# ------------------------------------------------------------------------------------------------- RNN
def test_rnn_official_parameter_count_grab() -> None:
    backbone = RNNBackbone(n_features=165, n_action=4, nz=128, nh_rnn=128, nh_mlp=[300, 200], use_bn=True,
                           kernel="reference")
    assert sum(p.numel() for p in backbone.parameters()) == 1_162_541


def _reference_decode(bb: RNNBackbone, history: Tensor, action: Tensor, z: Tensor, horizon: int) -> Tensor:
    """The official ``ActVAE.decode`` loop with ``torch.nn.GRUCell`` (batch-first), same parameters, written
    here independently of both kernels (the action through ``Linear(one_hot)``, not the column gather)."""
    _, h_n = bb.x_rnn(history)
    h_x = h_n[0]
    h_a = bb.act_embed(F.one_hot(action, bb.n_action).to(history.dtype))
    h = bb.drnn_mlp(h_x)
    x_last = history[:, -1]
    y = x_last
    out = []
    for _ in range(horizon):
        h = bb.d_rnn(torch.cat([h_x, h_a, z, y], dim=1), h)
        y = bb.d_out(bb.d_mlp(h)) + x_last
        out.append(y)
    return torch.stack(out, dim=1)


def _reference_posterior(bb: RNNBackbone, batch: MotionBatch) -> tuple[Tensor, Tensor]:
    """Official ``ActVAE.encode`` (posterior half) with ``torch.nn.GRU`` over the whole padded future."""
    _, h_n = bb.x_rnn(batch.history)
    out, _ = bb.e_rnn(batch.future)
    h_y = out[torch.arange(out.shape[0]), batch.end_index]
    h_a = bb.act_embed(F.one_hot(batch.action, bb.n_action).to(batch.history.dtype))
    h = bb.e_mlp(torch.cat([h_n[0], h_y, h_a], dim=1))
    return bb.e_mu(h), bb.e_logvar(h)


def _grads(out: Tensor, weight: Tensor, params: list[Tensor]) -> list[Tensor | None]:
    return list(torch.autograd.grad((out * weight).sum(), params, allow_unused=True))


@pytest.mark.parametrize("kernel", ["fused", "reference"])
def test_rnn_decoder_matches_grucell_reference(kernel: str) -> None:
    torch.manual_seed(0)
    bb = make_rnn(kernel=kernel).double()
    batch = make_batch(dtype=torch.float64)
    z = torch.randn(B, bb.nz, dtype=torch.float64, requires_grad=True)
    got = bb.decode(batch.history, batch.action, z, H)
    ref = _reference_decode(bb, batch.history, batch.action, z, H)
    torch.testing.assert_close(got, ref, rtol=0, atol=1e-12)
    params = [z, *bb.parameters()]
    w = torch.randn_like(got)
    for g_got, g_ref in zip(_grads(got, w, params), _grads(ref, w, params), strict=True):
        assert (g_got is None) == (g_ref is None)
        if g_got is not None:
            torch.testing.assert_close(g_got, g_ref, rtol=0, atol=1e-10)


@pytest.mark.parametrize("kernel", ["fused", "reference"])
def test_rnn_decoder_float32_close_to_reference(kernel: str) -> None:
    torch.manual_seed(0)
    bb = make_rnn(kernel=kernel)
    batch = make_batch()
    z = torch.randn(B, bb.nz)
    torch.testing.assert_close(
        bb.decode(batch.history, batch.action, z, H),
        _reference_decode(bb, batch.history, batch.action, z, H),
        rtol=1e-5,
        atol=1e-5,
    )


@pytest.mark.parametrize("kernel", ["fused", "reference"])
def test_rnn_posterior_matches_reference_and_ignores_tail(kernel: str) -> None:
    torch.manual_seed(0)
    bb = make_rnn(use_bn=False, kernel=kernel).double()
    batch = make_batch(dtype=torch.float64)
    mu, logvar = bb.posterior(batch.history, batch.future, batch.end_index, batch.mask, batch.action)
    mu_r, logvar_r = _reference_posterior(bb, batch)
    torch.testing.assert_close(mu, mu_r, rtol=0, atol=1e-12)
    torch.testing.assert_close(logvar, logvar_r, rtol=0, atol=1e-12)
    params = list(bb.parameters())
    w = torch.randn_like(mu)
    for g_got, g_ref in zip(_grads(mu + logvar, w, params), _grads(mu_r + logvar_r, w, params), strict=True):
        assert (g_got is None) == (g_ref is None)
        if g_got is not None:
            torch.testing.assert_close(g_got, g_ref, rtol=0, atol=1e-10)
    # frames after a row's end_index do not matter; frames up to it (T0 filler included) do
    future = batch.future.clone()
    row = 0
    future[row, int(batch.end_index[row]) + 1 :] += 10.0
    mu2, _ = bb.posterior(batch.history, future, batch.end_index, batch.mask, batch.action)
    torch.testing.assert_close(mu2, mu, rtol=0, atol=0)
    future[row, int(batch.end_index[row])] += 1.0
    mu3, _ = bb.posterior(batch.history, future, batch.end_index, batch.mask, batch.action)
    assert not torch.allclose(mu3[row], mu[row])


def test_rnn_recurrence_gradcheck() -> None:
    g = torch.Generator().manual_seed(0)

    def rnd(*shape: int) -> Tensor:
        return (torch.randn(*shape, generator=g, dtype=torch.float64) * 0.5).requires_grad_()

    b, t_len, nh, width, d = 3, 4, 2, 3, 2
    ws = Workspace()  # shared across gradcheck's many forwards and repeated backwards
    batch_sizes = [3, 3, 2, 1]  # packed layout: row lengths 4, 3, 2
    assert torch.autograd.gradcheck(
        lambda x, wi, bi, wh, bh: _PackedGRU.apply(x, wi, bi, wh, bh, batch_sizes, ws, True),
        (rnd(sum(batch_sizes), d), rnd(3 * nh, d), rnd(3 * nh), rnd(3 * nh, nh), rnd(3 * nh)),
    )
    mlp = (rnd(5, nh), rnd(5), rnd(width, 5), rnd(width))
    assert torch.autograd.gradcheck(
        lambda gi0, gic, h0, w, bias, wya, wout, c, *m: _DecoderRecurrence.apply(
            gi0, gic, h0, w, bias, wya, wout, c, t_len, ws, True, *m
        ),
        (rnd(b, 3 * nh), rnd(b, 3 * nh), rnd(b, nh), rnd(3 * nh, nh), rnd(3 * nh), rnd(3 * nh, width))
        + (rnd(d, width), rnd(b, d), *mlp),
    )


def test_rnn_workspace_reuse_is_safe() -> None:
    """Scratch buffers are reused across steps without changing results or breaking retained graphs."""
    torch.manual_seed(0)
    model = make_wat(make_rnn(use_bn=False)).double()
    batch = make_batch(dtype=torch.float64)

    def grads() -> list[Tensor]:
        model.zero_grad()
        loss, _ = model.loss(batch, torch.Generator().manual_seed(0))
        loss.backward()
        return [p.grad.clone() for p in model.parameters() if p.grad is not None]

    first = grads()
    for _ in range(2):  # now served from the workspace
        for a, b in zip(first, grads(), strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=0)
    with torch.no_grad():  # no-grad calls hand their buffers straight back
        model.sample(batch.history, batch.action, 2, H, torch.Generator().manual_seed(0))
    pool = model.backbone._workspace._free
    assert pool
    # a retained graph keeps its buffers: backpropagating it again, even after other steps, is exact
    model.zero_grad()
    loss, _ = model.loss(batch, torch.Generator().manual_seed(0))
    loss.backward(retain_graph=True)
    grads()
    model.zero_grad()
    loss.backward()
    for a, b in zip(first, [p.grad for p in model.parameters() if p.grad is not None], strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    # a graph hands its buffers back when it is dropped, with or without a backward pass
    del loss
    gc.collect()
    n_free = len(pool)
    loss, _ = model.loss(batch, torch.Generator().manual_seed(0))
    assert len(model.backbone._workspace._free) < n_free
    del loss
    gc.collect()
    assert len(model.backbone._workspace._free) == n_free


# ------------------------------------------------------------------------------------------ Transformer
def test_transformer_requires_nz_equal_d_model() -> None:
    with pytest.raises(ValueError, match="nz == d_model"):
        TransformerBackbone(
            n_features=D, n_action=A, nz=4, d_model=8, n_head=2, n_layer=1, d_ff=8, dropout=0.0, max_len=32
        )


def test_transformer_posterior_ignores_masked_future_frames() -> None:
    torch.manual_seed(0)
    bb = make_transformer().eval()
    batch = make_batch()
    row = 1  # a pseudo-transition row: mask is 0 on its T0 filler frames and after end_index + P
    masked = (batch.mask[row] == 0).nonzero().flatten()
    visible = (batch.mask[row] == 1).nonzero().flatten()
    assert masked.numel() >= 2 and visible.numel() >= 1 and int(masked[0]) == 0
    mu, logvar = bb.posterior(batch.history, batch.future, batch.end_index, batch.mask, batch.action)
    future = batch.future.clone()
    future[row, masked] += 5.0
    mu2, logvar2 = bb.posterior(batch.history, future, batch.end_index, batch.mask, batch.action)
    torch.testing.assert_close(mu2, mu, rtol=0, atol=1e-6)
    torch.testing.assert_close(logvar2, logvar, rtol=0, atol=1e-6)
    future[row, visible[0]] += 1.0
    mu3, _ = bb.posterior(batch.history, future, batch.end_index, batch.mask, batch.action)
    assert not torch.allclose(mu3[row], mu[row], atol=1e-4)
    torch.testing.assert_close(mu3[0], mu[0], rtol=0, atol=1e-6)  # other rows are untouched


def test_decoder_attention_mask_pattern() -> None:
    n_cond, n_his, horizon = 2, 3, 4
    mask = decoder_attention_mask(n_cond, n_his, horizon, None)
    length = n_cond + n_his + horizon
    prefix = n_cond + n_his
    assert mask.shape == (length, length) and mask.dtype == torch.bool
    for i in range(length):
        for j in range(length):
            if i < prefix:
                allowed = j < prefix  # condition + history rows see condition + history only
            else:
                allowed = j < prefix or j <= i  # future row t sees the prefix and future <= t
            assert bool(mask[i, j]) == (not allowed), (i, j)


def test_transformer_decoder_is_causal() -> None:
    """Perturbing the decoder input at future position t changes outputs >= t only."""
    torch.manual_seed(0)
    bb = make_transformer().eval()
    batch = make_batch()
    z = torch.randn(B, bb.nz)
    base = bb.decode(batch.history, batch.action, z, H)
    t = 5

    def perturb(_module: nn.Module, _inputs: tuple[Tensor, ...], output: Tensor) -> Tensor:
        out = output.clone()
        out[:, N + t] += 3.0
        return out

    handle = bb.dec_pe.register_forward_hook(perturb)
    try:
        changed = bb.decode(batch.history, batch.action, z, H)
    finally:
        handle.remove()
    torch.testing.assert_close(changed[:, :t], base[:, :t], rtol=0, atol=1e-6)
    assert not torch.allclose(changed[:, t], base[:, t], atol=1e-4)


@pytest.mark.parametrize("use_bn", [True, False])
def test_fused_kernel_equals_the_reference_kernel_in_values_and_gradients(use_bn: bool) -> None:
    """The whole WAT loss (posterior, prior, decoder, every term) and its gradient w.r.t. every parameter,
    float64: the fused CPU recurrences compute the readable model's function to 1e-10."""
    torch.manual_seed(0)
    fused = make_wat(make_rnn(use_bn=use_bn, kernel="fused")).double()
    reference = make_wat(make_rnn(use_bn=use_bn, kernel="reference")).double()
    reference.load_state_dict(fused.state_dict())
    batch = make_batch(dtype=torch.float64)
    out = {}
    for name, model in (("fused", fused), ("reference", reference)):
        total, terms = model.loss(batch, torch.Generator().manual_seed(5))
        grads = torch.autograd.grad(total, list(model.parameters()))
        with torch.no_grad():
            sample = model.eval().sample(batch.history, batch.action, 3, H, torch.Generator().manual_seed(6))
        model.train()
        out[name] = (total, terms, grads, sample)
    (t_f, terms_f, g_f, s_f), (t_r, terms_r, g_r, s_r) = out["fused"], out["reference"]
    torch.testing.assert_close(t_f, t_r, rtol=0, atol=1e-10)
    for k in terms_f:
        torch.testing.assert_close(terms_f[k], terms_r[k], rtol=0, atol=1e-10)
    for (name, _), a, b in zip(fused.named_parameters(), g_f, g_r, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-10, msg=name)
    torch.testing.assert_close(s_f, s_r, rtol=0, atol=1e-10)


def test_auto_kernel_is_fused_on_the_cpu_also_under_autocast() -> None:
    bb = make_rnn(kernel="auto")
    assert bb.fused
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert bb.fused
    assert not make_rnn(kernel="reference").fused and make_rnn(kernel="fused").fused
    with pytest.raises(ValueError, match="kernel must be one of"):
        make_rnn(kernel="cudnn")


def _loss_and_grads(model: WAT, batch: MotionBatch, bf16: bool) -> tuple[Tensor, dict[str, Tensor], Tensor]:
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        total, terms = model.loss(batch, torch.Generator().manual_seed(5))
    grads = torch.autograd.grad(total, list(model.parameters()))
    assert all(g.dtype == torch.float32 for g in grads)  # the float32 master weights get float32 gradients
    return total, terms, torch.cat([g.flatten() for g in grads])


def test_bf16_autocast_keeps_float32_losses_and_the_fused_kernel_is_as_close_as_autocast_itself() -> None:
    """trainer.precision=bf16: under bfloat16 autocast every loss term is float32 (wat.losses.full_precision) and
    the fused kernel is as close to the float32 loss and gradient as the reference kernel under the same autocast
    (plain nn.GRU / nn.GRUCell, whose GEMMs autocast casts): within 1.25x its gradient error + 0.01. On this tiny
    random model bfloat16 itself moves the loss by ~1e-2 and the gradient by 7-10 % of its norm for both kernels
    (on the benchmark's 64-row shape: 4e-4 and 0.6 % fused, 6e-4 and 1.5 % reference)."""
    torch.manual_seed(0)
    fused = make_wat(make_rnn(kernel="fused"))
    reference = make_wat(make_rnn(kernel="reference"))
    reference.load_state_dict(fused.state_dict())
    batch = make_batch()
    t32, _, g32 = _loss_and_grads(reference, batch, bf16=False)
    err = {}
    for name, model in (("fused", fused), ("reference", reference)):
        total, terms, g = _loss_and_grads(model, batch, bf16=True)
        assert total.dtype == torch.float32 and all(v.dtype == torch.float32 for v in terms.values())
        err[name] = (float((total - t32).abs() / t32.abs()), float((g - g32).norm() / g32.norm()))
        assert err[name][0] < 2e-2 and err[name][1] < 0.2, (name, err[name])
        assert err[name][1] > 0  # bfloat16 really ran: the gradient is not the float32 one
    assert err["fused"][1] <= 1.25 * err["reference"][1] + 1e-2, err
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        s_f = fused.eval().sample(batch.history, batch.action, 3, H, torch.Generator().manual_seed(6))
        s_r = reference.eval().sample(batch.history, batch.action, 3, H, torch.Generator().manual_seed(6))
    torch.testing.assert_close(s_f.float(), s_r.float(), rtol=0, atol=5e-2)


def test_transformer_velocity_output_is_the_cumulative_sum_from_the_last_pose() -> None:
    torch.manual_seed(0)
    kw = dict(n_features=D, n_action=A, nz=8, d_model=8, n_head=2, n_layer=2, d_ff=16, dropout=0.0, max_len=64)
    vel = TransformerBackbone(**kw, output="velocity").eval()
    x = torch.randn(3, N, D)
    a = torch.tensor([0, 1, 2])
    z = torch.randn(3, 8)
    # the zero-initialised head starts from the static future: every frame is x_N
    assert torch.equal(vel.decode(x, a, z, H), x[:, -1:].expand(-1, H, -1))
    torch.nn.init.normal_(vel.dec_out.weight)
    torch.nn.init.normal_(vel.dec_out.bias)
    pose = TransformerBackbone(**kw, output="pose").eval()
    pose.load_state_dict(vel.state_dict())  # the same weights: pose gives x_N + v_t, velocity x_N + sum_{s<=t} v_s
    v = pose.decode(x, a, z, H) - x[:, -1:]
    y = vel.decode(x, a, z, H)
    manual = x[:, -1:].clone().expand(-1, H, -1).clone()
    for t in range(H):
        manual[:, t] = x[:, -1] + v[:, : t + 1].sum(1)
    torch.testing.assert_close(y, manual, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="output must be 'pose' or 'velocity'"):
        TransformerBackbone(**kw, output="acceleration")
