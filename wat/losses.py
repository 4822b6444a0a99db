"""WAT training-loss terms (paper Sec. 3.1–3.3, eq. 2–7), as pure named functions.

Every function takes batch-first tensors (motion ``(B, T, D)``, see ``wat.types``) and returns either a
scalar or a per-row vector; nothing here holds state or reads a config.  The WAT objective of the official
code (``docs/official-code.md``, "Losses") is assembled by the caller as::

    weighted_sum(
        {"rec": reconstruction(pred, target, mask, reduction),
         "smooth": dct_smoothness(history, pred, length=10, n_basis=5, squared=False),
         "last": last_frame_smoothness(history, pred),
         "kl": kl_gaussians(mu_q, logvar_q, mu_p, logvar_p).mean()},
        {"rec": 100.0, "smooth": 100.0, "last": 100.0, "kl": 1.0},
    )

Paper vs official code (both are available here, chosen by argument, never silently):

* reconstruction (eq. 3/5/7): the official GRAB/NTU/HumanAct12 script pools the masked squared error over
  every valid (sequence, frame) pair (``reduction="pooled"``); the BABEL script and eq. 7 average per
  sequence first (``reduction="per_sequence"``).
* smoothness (eq. 4): the paper squares the per-frame residual norm (``squared=True``); the official code
  uses the plain L2 norm (``squared=False``) and adds a last-frame term (:func:`last_frame_smoothness`)
  that is not in eq. 6.

Every loss term is computed in float32 or float64 even when the model ran under bfloat16 autocast
(``trainer.precision=bf16``): :func:`full_precision` leaves autocast and promotes bfloat16/float16 inputs.

Non-squared norms use :func:`_safe_norm`, which returns the exact Euclidean norm and a zero (finite)
sub-gradient where the vector is exactly zero, instead of the ``0 * inf = NaN`` of a plain ``sqrt``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterable, Mapping
from typing import TypeVar

import torch
from torch import Tensor

RECONSTRUCTION_REDUCTIONS: tuple[str, ...] = ("pooled", "per_sequence")
"""Allowed values of the ``reduction`` argument of :func:`reconstruction`."""

_MASK_EPS = 1e-10
"""Lower bound on a mask count, used only so that an all-zero mask gives ``0 / eps = 0`` instead of NaN."""


_F = TypeVar("_F", bound=Callable[..., Tensor])
_LOW = (torch.bfloat16, torch.float16)


def full_precision(fn: _F) -> _F:
    """Run a loss function outside autocast, its bfloat16/float16 tensor arguments promoted to float32.

    Under ``trainer.precision=bf16`` (:mod:`wat.precision`) a model's forward runs in autocast and its
    outputs may be bfloat16; every loss term is still computed and reduced in float32.  Other dtypes
    (float32, float64) pass through unchanged, so the function is exactly itself outside autocast.
    """

    def up(v: object) -> object:
        return v.float() if isinstance(v, Tensor) and v.dtype in _LOW else v

    @functools.wraps(fn)
    def wrapper(*args: object, **kwargs: object) -> Tensor:
        dev = next((v.device.type for v in (*args, *kwargs.values()) if isinstance(v, Tensor)), "cpu")
        with torch.autocast(device_type=dev, enabled=False):
            return fn(*map(up, args), **{k: up(v) for k, v in kwargs.items()})

    return wrapper  # type: ignore[return-value]


def _safe_norm(x: Tensor, dim: int = -1) -> Tensor:
    """Euclidean norm along ``dim`` with a finite gradient at exactly-zero vectors.

    The value is exact (no ``+ eps`` bias).  Where ``sum(x**2) == 0`` the returned norm is 0 and its
    gradient is 0 (a valid sub-gradient of ``||x||`` at the origin); elsewhere the gradient is the usual
    ``x / ||x||``.  This is the "double ``where``" trick: the square root is only ever evaluated (and
    differentiated) at strictly positive arguments.

    Args:
        x: any tensor.
        dim: dimension to reduce.

    Returns:
        ``x`` with ``dim`` reduced, holding ``||x||_2``.
    """
    sq = (x * x).sum(dim=dim)
    positive = sq > 0
    safe_sq = torch.where(positive, sq, torch.ones_like(sq))
    return torch.where(positive, safe_sq.sqrt(), torch.zeros_like(sq))


def _check_motion(name: str, x: Tensor) -> None:
    if x.ndim != 3:
        raise ValueError(f"{name} must be (B, T, D), got shape {tuple(x.shape)}")


def dct_matrix(n: int, dtype: torch.dtype = torch.float64, device=None) -> Tensor:
    """Orthonormal DCT-II matrix (the official ``get_dct_matrix``; paper Sec. 3.2, eq. 4).

    ``D[k, i] = w_k cos(pi (i + 1/2) k / n)`` with ``w_0 = sqrt(1/n)`` and ``w_k = sqrt(2/n)`` for ``k >= 1``.
    Row ``k`` is the ``k``-th (increasing-frequency) basis vector, so ``D @ z`` gives the DCT coefficients of
    a time series ``z`` of length ``n``.  ``D`` is orthogonal, hence its inverse is ``D.T``.  It equals
    ``scipy.fft.dct(np.eye(n), type=2, norm="ortho", axis=0)``.

    The entries are computed in float64 and then cast to ``dtype``.

    Args:
        n: number of time samples (``>= 1``).
        dtype: dtype of the returned matrix.
        device: device of the returned matrix.

    Returns:
        ``(n, n)`` tensor ``D``.

    Raises:
        ValueError: if ``n < 1``.
    """
    if n < 1:
        raise ValueError(f"dct_matrix needs n >= 1, got {n}")
    k = torch.arange(n, dtype=torch.float64).unsqueeze(1)
    i = torch.arange(n, dtype=torch.float64).unsqueeze(0)
    d = torch.cos(math.pi * (i + 0.5) * k / n)
    w = torch.full((n, 1), math.sqrt(2.0 / n), dtype=torch.float64)
    w[0, 0] = math.sqrt(1.0 / n)
    return (w * d).to(dtype=dtype, device=device)


@full_precision
def reconstruction(pred: Tensor, target: Tensor, mask: Tensor, reduction: str) -> Tensor:
    """Masked squared-L2 reconstruction loss (paper eq. 3, 5 and 7).

    Per frame, ``e_bt = ||pred_bt - target_bt||_2^2`` (summed over the pose dimension).  Frames with
    ``mask == 0`` (the ``T0`` unsupervised transition frames and the unused tail) are excluded.

    * ``reduction="pooled"`` (official GRAB / NTU / HumanAct12):
      ``sum_{b,t} m_bt e_bt / sum_{b,t} m_bt`` -- every valid (sequence, frame) pair weighs the same, so
      long sequences weigh more.
    * ``reduction="per_sequence"`` (eq. 7 applied per sequence, official BABEL):
      ``mean_b [ sum_t m_bt e_bt / max(sum_t m_bt, eps) ]`` -- a row whose mask is all zero contributes 0
      (and still counts in the mean over ``b``).

    ``eps = 1e-10`` only guards against ``0 / 0``; since mask counts are integers, it never changes the value
    of a row (or batch) with at least one valid frame.  The pooled form uses the same guard, so an all-zero
    batch mask gives 0, not NaN.

    Args:
        pred: ``(B, H, D)`` predicted future.
        target: ``(B, H, D)`` target future.
        mask: ``(B, H)`` 1 on supervised frames, 0 elsewhere (any real dtype; cast to ``pred``'s).
        reduction: ``"pooled"`` or ``"per_sequence"``.

    Returns:
        Scalar loss.

    Raises:
        ValueError: on an unknown ``reduction`` or mismatched shapes.
    """
    if reduction not in RECONSTRUCTION_REDUCTIONS:
        raise ValueError(f"unknown reduction {reduction!r}; allowed values: {RECONSTRUCTION_REDUCTIONS}")
    _check_motion("pred", pred)
    if target.shape != pred.shape:
        raise ValueError(f"target shape {tuple(target.shape)} != pred shape {tuple(pred.shape)}")
    if mask.shape != pred.shape[:2]:
        raise ValueError(f"mask must be (B, H) = {tuple(pred.shape[:2])}, got {tuple(mask.shape)}")
    m = mask.to(dtype=pred.dtype)
    err = ((pred - target) ** 2).sum(dim=-1)  # (B, H)
    masked = err * m
    if reduction == "pooled":
        return masked.sum() / m.sum().clamp_min(_MASK_EPS)
    per_row = masked.sum(dim=1) / m.sum(dim=1).clamp_min(_MASK_EPS)  # (B,)
    return per_row.mean()


@full_precision
def dct_smoothness(history: Tensor, pred: Tensor, length: int, n_basis: int, squared: bool) -> Tensor:
    """DCT temporal-smoothness prior across the history/prediction junction (paper eq. 4).

    ``Z = [x_{N-L+1}, ..., x_N, yhat_1, ..., yhat_L]`` (``2L`` frames: the last ``L`` history poses and the
    first ``L`` predicted ones).  ``Z~`` is its projection onto the first ``M`` DCT-II bases along time,
    ``Z~ = D[:M].T @ D[:M] @ Z`` with ``D = dct_matrix(2L)`` (the official ``idct[:, :M] @ dct[:M] @ z``).
    The loss is ``mean_{b, i} ||z_bi - z~_bi||_2^2`` if ``squared`` (eq. 4, ``1/(2L) sum_i``, then averaged
    over the batch), else ``mean_{b, i} ||z_bi - z~_bi||_2`` (the official code's non-squared norm; computed
    with an exact norm whose gradient is 0 where the residual is exactly zero, see :func:`_safe_norm`).

    The DCT matrix is built in the (promoted) dtype and on the device of the inputs, so float32 inputs
    give a float32 loss.

    Args:
        history: ``(B, N, D)`` observed poses.
        pred: ``(B, H, D)`` predicted future (``yhat_1`` is ``pred[:, 0]``).
        length: ``L``, frames taken on each side of the junction; ``1 <= L <= min(N, H)``.
        n_basis: ``M``, number of low-frequency bases kept; ``1 <= M <= 2L``.
        squared: square the per-frame residual norm (paper) or not (official code).

    Returns:
        Scalar loss.

    Raises:
        ValueError: on invalid ``length`` / ``n_basis`` or mismatched shapes.
    """
    _check_motion("history", history)
    _check_motion("pred", pred)
    if history.shape[0] != pred.shape[0] or history.shape[2] != pred.shape[2]:
        raise ValueError(f"history {tuple(history.shape)} and pred {tuple(pred.shape)} must share B and D")
    n_his, horizon = history.shape[1], pred.shape[1]
    if length < 1 or length > n_his or length > horizon:
        raise ValueError(
            f"length L={length} must satisfy 1 <= L <= N (history frames, {n_his}) and "
            f"L <= H (predicted frames, {horizon})"
        )
    if n_basis < 1 or n_basis > 2 * length:
        raise ValueError(f"n_basis M={n_basis} must satisfy 1 <= M <= 2L = {2 * length}")
    dtype = torch.promote_types(history.dtype, pred.dtype)
    z = torch.cat([history[:, n_his - length :], pred[:, :length]], dim=1).to(dtype)  # (B, 2L, D)
    d = dct_matrix(2 * length, dtype=dtype, device=z.device)[:n_basis]  # (M, 2L)
    z_tilde = d.transpose(0, 1) @ (d @ z)  # (B, 2L, D)
    resid = z - z_tilde
    if squared:
        per_frame = (resid * resid).sum(dim=-1)
    else:
        per_frame = _safe_norm(resid, dim=-1)
    return per_frame.mean()


@full_precision
def last_frame_smoothness(history: Tensor, pred: Tensor) -> Tensor:
    """Official extra junction term ``mean_b ||x_N - yhat_1||_2`` (not squared; not in paper eq. 6).

    The norm is exact, with a zero (finite) gradient where ``x_N == yhat_1`` exactly (see
    :func:`_safe_norm`).

    Args:
        history: ``(B, N, D)`` observed poses (``x_N`` is ``history[:, -1]``).
        pred: ``(B, H, D)`` predicted future (``yhat_1`` is ``pred[:, 0]``).

    Returns:
        Scalar loss.

    Raises:
        ValueError: on mismatched shapes.
    """
    _check_motion("history", history)
    _check_motion("pred", pred)
    if history.shape[0] != pred.shape[0] or history.shape[2] != pred.shape[2]:
        raise ValueError(f"history {tuple(history.shape)} and pred {tuple(pred.shape)} must share B and D")
    if history.shape[1] < 1 or pred.shape[1] < 1:
        raise ValueError("history and pred need at least one frame each")
    return _safe_norm(history[:, -1] - pred[:, 0], dim=-1).mean()


@full_precision
def kl_gaussians(mu_q: Tensor, logvar_q: Tensor, mu_p: Tensor, logvar_p: Tensor) -> Tensor:
    """KL between diagonal Gaussians, summed over latent dims, per row (paper eq. 2).

    ``KL(N(mu_q, diag(s_q^2)) || N(mu_p, diag(s_p^2)))
    = 1/2 sum_d [ log(s_p^2 / s_q^2) + (s_q^2 + (mu_q - mu_p)^2) / s_p^2 - 1 ]`` with ``s^2 = exp(logvar)``.
    ``q`` is the posterior and ``p`` the learned prior.  The ratio ``s_q^2 / s_p^2`` is computed as
    ``exp(logvar_q - logvar_p)`` for numerical stability.  The caller averages over rows (the official code
    divides by the augmented batch size).

    Args:
        mu_q: ``(B, nz)`` posterior mean.
        logvar_q: ``(B, nz)`` posterior log-variance.
        mu_p: ``(B, nz)`` prior mean.
        logvar_p: ``(B, nz)`` prior log-variance.

    Returns:
        ``(B,)`` KL per row.

    Raises:
        ValueError: if the four shapes differ or are not 2-D.
    """
    shapes = {tuple(t.shape) for t in (mu_q, logvar_q, mu_p, logvar_p)}
    if len(shapes) != 1 or mu_q.ndim != 2:
        raise ValueError(
            "mu_q, logvar_q, mu_p, logvar_p must all be (B, nz), got "
            f"{[tuple(t.shape) for t in (mu_q, logvar_q, mu_p, logvar_p)]}"
        )
    diff = mu_q - mu_p
    terms = logvar_p - logvar_q + torch.exp(logvar_q - logvar_p) + diff * diff * torch.exp(-logvar_p) - 1.0
    return 0.5 * terms.sum(dim=-1)


def check_weights(owner: str, weights: Mapping[str, float], keys: Iterable[str]) -> dict[str, float]:
    """A method's loss weights as floats, checked to have exactly ``keys`` (a constructor's guard).

    Args:
        owner: who asks (named in the error), e.g. ``"ACTOR"``.
        weights: name -> weight, from the config.
        keys: the names of the method's loss terms.

    Raises:
        ValueError: naming the missing and the unexpected keys.
    """
    order = list(keys)
    want, got = set(order), set(weights)
    if got != want:
        raise ValueError(f"{owner} weights must have exactly the keys {sorted(want)}; missing {sorted(want - got)}, "
                         f"unexpected {sorted(got - want)}")
    return {k: float(weights[k]) for k in order}


def check_reduction(reduction: str) -> str:
    """``reduction`` if it is one of :data:`RECONSTRUCTION_REDUCTIONS` (a constructor's guard), else ValueError."""
    if reduction not in RECONSTRUCTION_REDUCTIONS:
        raise ValueError(f"rec_reduction must be one of {RECONSTRUCTION_REDUCTIONS}, got {reduction!r}")
    return reduction


def weighted_sum(terms: Mapping[str, Tensor], weights: Mapping[str, float]) -> Tensor:
    """Named weighted sum of loss terms (paper eq. 6; official 4-lambda form).

    ``sum_k weights[k] * terms[k]``.  For WAT the keys are ``rec``, ``smooth``, ``last`` and ``kl``
    (official weights e.g. GRAB ``{rec: 100, smooth: 100, last: 100, kl: 1}``).  Weights are always named,
    never positional, and both mappings must have exactly the same keys.

    Args:
        terms: name -> scalar loss tensor.
        weights: name -> weight.

    Returns:
        Scalar total loss.

    Raises:
        ValueError: if the key sets differ (naming missing and extra keys) or are empty.
    """
    term_keys, weight_keys = set(terms), set(weights)
    if term_keys != weight_keys:
        missing = sorted(term_keys - weight_keys)
        extra = sorted(weight_keys - term_keys)
        raise ValueError(
            f"loss terms and weights must have the same keys: terms without a weight: {missing}; "
            f"weights without a term: {extra}"
        )
    if not term_keys:
        raise ValueError("weighted_sum needs at least one term")
    total: Tensor | None = None
    for key, value in terms.items():
        part = float(weights[key]) * value
        total = part if total is None else total + part
    assert total is not None
    return total
