"""Per-action diversity of K samples (paper Sec. 4.2, eq. 10 Div and eq. 11 Div_w)."""

from __future__ import annotations

import torch
from torch import Tensor

from wat.metrics.dtw import dtw, dtw_fastdtw

__all__ = ["diversity", "diversity_dtw"]


def diversity(samples: Tensor) -> Tensor:
    """Div of eq. 10: mean pairwise per-frame L2 distance among the K samples of each group.

    ``Div_g = 2/(K(K−1)) Σ_{i<j} (1/T) Σ_t ||ŷ_t^i − ŷ_t^j||₂``.  The official evaluation applies it
    to the first ``max_len − t_his`` future frames of the full-length predictions, ignoring the stop
    (``docs/official-code.md``, "Evaluation: Div"); slice ``samples`` accordingly before calling.  Distances are
    computed directly (``torch.cdist`` without the matmul shortcut), so identical samples give 0.

    Args:
        samples: ``(G, K, T, D)`` with ``K >= 2`` samples per group (e.g. one history and label).

    Returns:
        ``(G,)`` diversity per group, in the dtype of ``samples``.
    """
    if samples.dim() != 4 or samples.shape[1] < 2:
        raise ValueError(f"samples must be (G, K >= 2, T, D), got {tuple(samples.shape)}")
    g, k, t, _ = samples.shape
    x = samples.transpose(1, 2)  # (G, T, K, D)
    dist = torch.cdist(x, x, compute_mode="donot_use_mm_for_euclid_dist")  # (G, T, K, K)
    iu, ju = torch.triu_indices(k, k, offset=1, device=samples.device)
    return dist[:, :, iu, ju].mean(dim=(1, 2))


def diversity_dtw(samples: Tensor, lengths: Tensor, backend: str = "exact", chunk: int | None = 64) -> Tensor:
    """Div_w of eq. 11: mean over sample pairs of the DTW cost per path cell.

    For every group ``g`` and pair ``i < j``: DTW between sample ``i`` truncated to
    ``lengths[g, i]`` frames and sample ``j`` truncated to ``lengths[g, j]``; the pair value is
    ``cost / path_len`` (``T_{i,j}`` of eq. 11 is the warping-path length); the group value is the
    mean over the ``K(K−1)/2`` pairs.

    Args:
        samples: ``(G, K, T, D)`` predictions, padded after their lengths (padding is ignored).
        lengths: ``(G, K)`` int lengths in ``[1, T]`` (e.g. from ``stop_lengths``).
        backend: ``"exact"`` for :func:`~wat.metrics.dtw.dtw` (the official, exact DTW) or
            ``"fastdtw"`` for the approximate :func:`~wat.metrics.dtw.dtw_fastdtw` (radius 1).
        chunk: pairs per call of the DTW backend; bounds the memory of the gathered pairs.

    Returns:
        ``(G,)`` Div_w per group, in the dtype of ``samples``.
    """
    if samples.dim() != 4 or samples.shape[1] < 2:
        raise ValueError(f"samples must be (G, K >= 2, T, D), got {tuple(samples.shape)}")
    if backend not in ("exact", "fastdtw"):
        raise ValueError(f"backend must be 'exact' or 'fastdtw', got {backend!r}")
    g, k = samples.shape[:2]
    lengths = torch.as_tensor(lengths, device=samples.device).to(torch.int64)
    if lengths.shape != (g, k):
        raise ValueError(f"lengths must be (G, K) = {(g, k)}, got {tuple(lengths.shape)}")
    iu, ju = torch.triu_indices(k, k, offset=1, device=samples.device)
    npair = iu.numel()
    gi = torch.arange(g, device=samples.device).repeat_interleave(npair)
    ii, jj = iu.repeat(g), ju.repeat(g)
    la_all, lb_all = lengths[gi, ii], lengths[gi, jj]
    total = gi.numel()
    vals = torch.empty(total, dtype=samples.dtype, device=samples.device)
    step = total if chunk is None else max(1, int(chunk))
    # Gather the pairs chunk by chunk, pairs of similar lengths together (each chunk is cropped to its
    # longest lengths inside dtw); values are written back in (group, pair) order.
    order = torch.argsort(torch.maximum(la_all, lb_all), stable=True)
    for s in range(0, total, step):
        rows = order[s : s + step]
        a, b = samples[gi[rows], ii[rows]], samples[gi[rows], jj[rows]]
        la, lb = la_all[rows], lb_all[rows]
        if backend == "exact":
            cost, plen = dtw(a, b, la, lb, chunk=None)
        else:
            cost, plen = dtw_fastdtw(a, b, la, lb)
        vals[rows] = cost / plen.to(cost.dtype)
    return vals.view(g, npair).mean(dim=1)
