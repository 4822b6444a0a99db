"""Best-of-K displacement error against the ground truth (paper Sec. 4.2, eq. 12 ADE and ADE_w)."""

from __future__ import annotations

import torch
from torch import Tensor

from wat.metrics.dtw import dtw

__all__ = ["ade", "ade_dtw"]


def _check_ranks(samples: Tensor, target: Tensor) -> None:
    """Raise unless ``samples`` is ``(B, K, T, D)`` and ``target`` is ``(B, T_gt, D)``."""
    if samples.dim() != 4 or target.dim() != 3:
        raise ValueError(
            f"expected (B, K, T, D) and (B, T_gt, D), got {tuple(samples.shape)}, {tuple(target.shape)}"
        )


def ade(samples: Tensor, target: Tensor, target_len: Tensor) -> Tensor:
    """ADE of eq. 12: ``min_k (1/T_b) Σ_{t<T_b} ||ŷ_t^k − y_t||₂`` with ``T_b = target_len[b]``.

    The first ``T_b`` frames of each full-length sample are compared frame by frame with the
    ground-truth future (``docs/official-code.md``, "Evaluation: ADE and ADE_w"); padding beyond
    ``target_len`` is ignored.

    Args:
        samples: ``(B, K, T, D)`` predicted futures, ``T >= max(target_len)``.
        target: ``(B, T_gt_max, D)`` ground-truth futures, padded after ``target_len``.
        target_len: ``(B,)`` int lengths in ``[1, min(T, T_gt_max)]``.

    Returns:
        ``(B,)`` minimum over the K samples, in the dtype of ``samples``.
    """
    _check_ranks(samples, target)
    b, _, t, _ = samples.shape
    target_len = torch.as_tensor(target_len, device=samples.device).reshape(-1).to(torch.int64)
    if target_len.numel() != b:
        raise ValueError(f"target_len must have B = {b} entries")
    tm = int(target_len.max())
    if target_len.min() < 1 or tm > min(t, target.shape[1]):
        raise ValueError("target_len must lie in [1, min(T, T_gt_max)]")
    diff = samples[:, :, :tm] - target[:, None, :tm].to(samples.dtype)
    err = torch.linalg.vector_norm(diff, dim=-1)  # (B, K, tm)
    mask = (torch.arange(tm, device=samples.device) < target_len[:, None]).to(err.dtype)  # (B, tm)
    per_sample = (err * mask[:, None]).sum(dim=-1) / target_len[:, None].to(err.dtype)
    return per_sample.min(dim=1).values


def ade_dtw(
    samples: Tensor, sample_len: Tensor, target: Tensor, target_len: Tensor, chunk: int | None = 64
) -> Tensor:
    """ADE_w (paper Sec. 4.2): ``min_k`` of the DTW cost per path cell between sample k and the ground truth.

    Each sample is truncated to ``sample_len[b, k]`` frames (its stop) and the ground truth to
    ``target_len[b]`` frames; the pair value is ``cost / path_len`` of :func:`~wat.metrics.dtw.dtw`
    (sample first, ground truth second).

    Args:
        samples: ``(B, K, T, D)`` predicted futures.
        sample_len: ``(B, K)`` int lengths in ``[1, T]``.
        target: ``(B, T_gt_max, D)`` ground-truth futures.
        target_len: ``(B,)`` int lengths in ``[1, T_gt_max]``.
        chunk: passed to :func:`~wat.metrics.dtw.dtw`.

    Returns:
        ``(B,)`` minimum over the K samples, in the dtype of ``samples``.
    """
    _check_ranks(samples, target)
    b, k, t, d = samples.shape
    sample_len = torch.as_tensor(sample_len).to(torch.int64)
    target_len = torch.as_tensor(target_len).reshape(-1).to(torch.int64)
    if sample_len.shape != (b, k) or target_len.numel() != b:
        raise ValueError(f"sample_len must be (B, K) = {(b, k)} and target_len (B,)")
    a = samples.reshape(b * k, t, d)
    y = target.to(samples.dtype).repeat_interleave(k, dim=0)
    cost, plen = dtw(a, y, sample_len.reshape(-1), target_len.repeat_interleave(k), chunk=chunk)
    return (cost / plen.to(cost.dtype)).view(b, k).min(dim=1).values
