"""Dynamic Time Warping between batches of variable-length motions (paper Sec. 4.2, Div_w eq. 11, ADE_w).

:func:`dtw` is the exact classic DTW that the official evaluation uses (``utils/dtw.py``:
``torch.cdist`` frame costs + numba ``integrate_cost``; ``docs/official-code.md``, "Evaluation: DTW and
Div_w"), batched over pairs as an anti-diagonal wavefront in torch.  :func:`dtw_fastdtw` wraps the
approximate ``fastdtw`` package as a comparison backend only.

Path length.  Both functions return the number of cells on the optimal warping path, which is what
eq. 11 divides by (``T_{i,j}``).  The official numba kernel returns this true length with numba
0.57.1 but, compiled with numba 0.68.1, returns ``len_a`` (the first sequence's length) instead while
the cost stays correct (``docs/official-code.md``, "Evaluation: DTW and Div_w"); this module always
returns the true path length.  The official counter also skips path cells whose local distance is
exactly 0; here every path cell counts (identical sequences give ``T``), which differs only where
frames coincide exactly.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

__all__ = ["dtw", "dtw_fastdtw"]


def _check_pairs(a: Tensor, b: Tensor, len_a: Tensor, len_b: Tensor) -> tuple[Tensor, Tensor]:
    if a.dim() != 3 or b.dim() != 3:
        raise ValueError(f"a and b must be (P, T, D), got {tuple(a.shape)} and {tuple(b.shape)}")
    if a.shape[0] != b.shape[0] or a.shape[2] != b.shape[2]:
        raise ValueError(f"a and b disagree on P or D: {tuple(a.shape)} vs {tuple(b.shape)}")
    p = a.shape[0]
    len_a = torch.as_tensor(len_a).reshape(-1).to(torch.int64).cpu()
    len_b = torch.as_tensor(len_b).reshape(-1).to(torch.int64).cpu()
    if len_a.numel() != p or len_b.numel() != p:
        raise ValueError(f"len_a and len_b must have P = {p} entries")
    if p and (len_a.min() < 1 or len_b.min() < 1 or len_a.max() > a.shape[1] or len_b.max() > b.shape[1]):
        raise ValueError("lengths must lie in [1, T] of their sequence")
    return len_a, len_b


def _wavefront(cost_t: Tensor, len_a: Tensor, len_b: Tensor) -> tuple[Tensor, Tensor]:
    """Accumulated cost and path length at ``(len_a − 1, len_b − 1)`` of a pair-last cost matrix.

    ``cost_t`` is ``(n1, n2, P)`` contiguous (pairs innermost).  Anti-diagonal ``d = i + j`` is
    processed for all pairs at once: its cells ``(i, d − i)``, ``i ∈ [lo, hi]``, form a strided view
    whose rows are contiguous blocks of ``P`` values, so nothing is gathered or copied.  The
    accumulated costs of the last three anti-diagonals live in three ``(n1 + 1, P)`` buffers indexed
    by ``k = i + 1`` (``k = 0`` is the virtual row ``i = −1``), the path lengths in three matching
    integer buffers updated through the same selection as the costs.
    """
    n1, n2, p = cost_t.shape
    dev, dt = cost_t.device, cost_t.dtype
    ldt = torch.int16 if n1 + n2 < 2**15 else torch.int32
    inf = float("inf")
    acc = [torch.full((n1 + 1, p), inf, dtype=dt, device=dev) for _ in range(3)]
    plen = [torch.zeros((n1 + 1, p), dtype=ldt, device=dev) for _ in range(3)]
    # Scratch buffers, sliced to the current anti-diagonal's width (no allocation inside the loop).
    m1_buf = torch.empty((n1, p), dtype=dt, device=dev)
    l1_buf = torch.empty((n1, p), dtype=ldt, device=dev)
    tl_buf = torch.empty((n1, p), dtype=torch.bool, device=dev)
    td_buf = torch.empty((n1, p), dtype=torch.bool, device=dev)
    # Anti-diagonal d = -2 holds the virtual cell (-1, -1) with cost 0 and length 0 at k = 0, which
    # makes (0, 0) come out of the general recurrence as cost[0, 0] with path length 1.
    acc[(-2) % 3][0] = 0.0
    out_cost = torch.empty(p, dtype=dt, device=dev)
    out_len = torch.empty(p, dtype=ldt, device=dev)
    target = (len_a + len_b - 2).tolist()
    by_diag: dict[int, list[int]] = {}
    for idx, d in enumerate(target):
        by_diag.setdefault(d, []).append(idx)
    hits = {d: (len_a[rows].to(dev), torch.tensor(rows, device=dev)) for d, rows in by_diag.items()}
    s_1, s_2, s_p = cost_t.stride()
    base = cost_t.storage_offset()
    for d in range(max(target) + 1):
        lo, hi = max(0, d - n2 + 1), min(d, n1 - 1)
        w = hi - lo + 1
        c = cost_t.as_strided((w, p), (s_1 - s_2, s_p), base + lo * s_1 + (d - lo) * s_2)
        cur, prev1, prev2 = acc[d % 3], acc[(d - 1) % 3], acc[(d - 2) % 3]
        lcur, lprev1, lprev2 = plen[d % 3], plen[(d - 1) % 3], plen[(d - 2) % 3]
        # Predecessors of (i, d - i): (i-1, j-1) on d-2 at k = i, (i, j-1) on d-1 at k = i + 1,
        # (i-1, j) on d-1 at k = i.  Tie-break of the official integrate_cost: diagonal, (i, j-1), (i-1, j).
        left, up = prev1[lo + 1 : hi + 2], prev1[lo : hi + 1]
        tl, td, m1, l1 = tl_buf[:w], td_buf[:w], m1_buf[:w], l1_buf[:w]
        torch.le(left, up, out=tl)
        torch.where(tl, left, up, out=m1)
        torch.where(tl, lprev1[lo + 1 : hi + 2], lprev1[lo : hi + 1], out=l1)
        diag = prev2[lo : hi + 1]
        torch.le(diag, m1, out=td)
        dst = cur[lo + 1 : hi + 2]
        torch.where(td, diag, m1, out=dst)
        dst += c
        ldst = lcur[lo + 1 : hi + 2]
        torch.where(td, lprev2[lo : hi + 1], l1, out=ldst)
        ldst += 1
        # The cells just outside [lo, hi] on this anti-diagonal are read by the next two steps.
        cur[lo] = inf
        if hi + 2 <= n1:
            cur[hi + 2] = inf
        hit = hits.get(d)
        if hit is not None:
            k, rows = hit
            out_cost[rows] = cur[k, rows]
            out_len[rows] = lcur[k, rows]
    return out_cost, out_len.to(torch.int64)


try:  # numba is a declared dependency; the torch wavefront stays as a fallback and as a cross-check
    import numba

    @numba.njit(parallel=True, cache=True)
    def _dp_numba(cost: np.ndarray, len_a: np.ndarray, len_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Row-by-row DTW recursion over ``(P, n1, n2)`` local costs, pairs in parallel (same tie-break)."""
        p = cost.shape[0]
        out_c = np.empty(p, dtype=np.float64)
        out_l = np.empty(p, dtype=np.int64)
        for q in numba.prange(p):
            n, m = len_a[q], len_b[q]
            prev = np.full(m + 1, np.inf)  # row i-1, index j+1 (index 0 = column -1)
            prev_l = np.zeros(m + 1, dtype=np.int64)
            cur = np.empty(m + 1)
            cur_l = np.empty(m + 1, dtype=np.int64)
            prev[0] = 0.0  # the virtual cell (-1, -1)
            for i in range(n):
                cur[0] = np.inf
                cur_l[0] = 0
                for j in range(m):
                    diag, left, up = prev[j], cur[j], prev[j + 1]
                    if left <= up:
                        best, bl = left, cur_l[j]
                    else:
                        best, bl = up, prev_l[j + 1]
                    if diag <= best:
                        best, bl = diag, prev_l[j]
                    cur[j + 1] = best + cost[q, i, j]
                    cur_l[j + 1] = bl + 1
                prev[0] = np.inf
                prev, cur = cur, prev
                prev_l, cur_l = cur_l, prev_l
            out_c[q] = prev[m]
            out_l[q] = prev_l[m]
        return out_c, out_l

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - numba is a dependency
    HAVE_NUMBA = False


def dtw(
    a: Tensor,
    b: Tensor,
    len_a: Tensor,
    len_b: Tensor,
    chunk: int | None = 64,
    compute_mode: str = "use_mm_for_euclid_dist",
    impl: str = "auto",
) -> tuple[Tensor, Tensor]:
    """Exact DTW of ``P`` pairs with Euclidean frame cost, as the official ``integrate_cost`` (paper Sec. 4.2).

    Local cost ``c(i, j) = ||a_i − b_j||₂`` (``torch.cdist``, matmul mode by default, clamped at 0);
    accumulated cost ``D(i, j) = c(i, j) + min(D(i−1, j−1), D(i, j−1), D(i−1, j))`` with
    ``D(−1, −1) = 0``, all three steps with weight 1; ties prefer the diagonal, then ``(i, j−1)``,
    then ``(i−1, j)``.  No window or slope constraint.  The result is read at
    ``(len_a − 1, len_b − 1)``; frames beyond a pair's lengths (padding: any value, NaN included)
    cannot influence it since a monotone path never visits them.

    Args:
        a: ``(P, T1, D)`` first sequences, zero-padded (or anything) after ``len_a``.
        b: ``(P, T2, D)`` second sequences.
        len_a: ``(P,)`` int lengths in ``[1, T1]``.
        len_b: ``(P,)`` int lengths in ``[1, T2]``.
        chunk: pairs per wavefront (``None``: all at once).  Pairs are sorted by
            ``max(len_a, len_b)`` and processed ``chunk`` at a time, each chunk cropped to its longest
            lengths; memory is bounded by two ``chunk × T1 × T2`` cost matrices (the cdist output and
            its pair-last copy).  64 was fastest on a 2-core CPU for the GRAB eval shape.
        compute_mode: ``torch.cdist`` mode; ``"donot_use_mm_for_euclid_dist"`` is slower but exact
            for near-identical frames (the matmul mode has an absolute error of about
            ``sqrt(eps)·||frame||`` on tiny distances).
        impl: the recursion: ``"numba"`` (compiled, pairs in parallel, the default on CPU via
            ``"auto"``) or ``"torch"`` (the anti-diagonal wavefront, vectorised over pairs; any device).
            Both give the same cost and path length (tested against each other and brute force).

    Returns:
        ``(cost, path_len)``: ``(P,)`` accumulated cost in the (floating) dtype of the inputs and
        ``(P,)`` int64 number of cells on the optimal path (the *true* path length, which eq. 11
        divides by; the official numba kernel returns ``len_a`` instead under numba 0.68.1, see the
        module docstring).  ``cost / path_len`` is the per-pair value averaged by Div_w / ADE_w.
    """
    len_a, len_b = _check_pairs(a, b, len_a, len_b)
    if impl not in ("auto", "numba", "torch"):
        raise ValueError(f"impl must be 'auto', 'numba' or 'torch', got {impl!r}")
    if impl == "auto":
        impl = "numba" if HAVE_NUMBA and a.device.type == "cpu" else "torch"
    dt = torch.promote_types(a.dtype, b.dtype)
    if not dt.is_floating_point:
        dt = torch.get_default_dtype()
    p = a.shape[0]
    cost = torch.empty(p, dtype=dt, device=a.device)
    plen = torch.empty(p, dtype=torch.int64, device=a.device)
    if p == 0:
        return cost, plen
    step = p if chunk is None else max(1, int(chunk))
    # Pairs of similar lengths share a chunk, so that cropping each chunk to its longest lengths
    # saves work; results are scattered back to the input order.
    order = torch.argsort(torch.maximum(len_a, len_b), stable=True) if step < p else torch.arange(p)
    for s in range(0, p, step):
        rows = order[s : s + step]
        la, lb = len_a[rows], len_b[rows]
        n1, n2 = int(la.max()), int(lb.max())
        rows_dev = rows.to(a.device)
        xa = a[rows_dev, :n1].to(dt)
        xb = b[rows_dev, :n2].to(dt)
        c = torch.cdist(xa, xb, compute_mode=compute_mode).clamp_min_(0.0)  # (P, n1, n2)
        del xa, xb
        if impl == "numba" and c.device.type == "cpu":
            cn, pn = _dp_numba(c.numpy(), la.numpy(), lb.numpy())
            cc, pl = torch.from_numpy(cn).to(dt), torch.from_numpy(pn)
        else:
            c = c.permute(1, 2, 0).contiguous()  # (n1, n2, P): anti-diagonal rows become contiguous
            cc, pl = _wavefront(c, la, lb)
        del c
        cost[rows_dev] = cc
        plen[rows_dev] = pl.to(plen.device)
    return cost, plen


def dtw_fastdtw(a: Tensor, b: Tensor, len_a: Tensor, len_b: Tensor, radius: int = 1) -> tuple[Tensor, Tensor]:
    """Approximate DTW with the ``fastdtw`` package (comparison backend only; paper Sec. 4.2 uses exact DTW).

    FastDTW (Salvador & Chan) restricts the dynamic program to a window around the path found at a
    coarser resolution, so its cost is that of a *feasible* path: never below the exact cost, equal
    to it on smooth high-dimensional motions in practice, but tens of percent above it on low-D or
    rough signals at ``radius = 1`` (``docs/evaluation.md``, "Exact DTW and fastdtw").  Its default frame distance for
    multi-dimensional frames is the **L1** norm, not the Euclidean one; this wrapper passes
    ``dist=2`` (Euclidean p-norm) explicitly.  Its own tie-break (prefers ``(i−1, j)``, then
    ``(i, j−1)``, then the diagonal) differs from :func:`dtw`, which only matters for the path
    length on exact ties.  Runs one pair at a time in Python, in float64.

    Args:
        a: ``(P, T1, D)`` first sequences.
        b: ``(P, T2, D)`` second sequences.
        len_a: ``(P,)`` int lengths in ``[1, T1]``.
        len_b: ``(P,)`` int lengths in ``[1, T2]``.
        radius: fastdtw search radius (1 is the package default).

    Returns:
        ``(cost, path_len)``: ``(P,)`` cost in the dtype of the inputs and ``(P,)`` int64 path length
        ``len(path)``.

    Raises:
        ImportError: if the ``fastdtw`` package is not installed.
    """
    from fastdtw import fastdtw

    len_a, len_b = _check_pairs(a, b, len_a, len_b)
    dt = torch.promote_types(a.dtype, b.dtype)
    if not dt.is_floating_point:
        dt = torch.get_default_dtype()
    xa = a.detach().cpu().to(torch.float64).numpy()
    xb = b.detach().cpu().to(torch.float64).numpy()
    p = a.shape[0]
    cost = np.empty(p, dtype=np.float64)
    plen = np.empty(p, dtype=np.int64)
    for i in range(p):
        c, path = fastdtw(xa[i, : int(len_a[i])], xb[i, : int(len_b[i])], radius=radius, dist=2)
        cost[i] = c
        plen[i] = len(path)
    return torch.from_numpy(cost).to(dtype=dt, device=a.device), torch.from_numpy(plen).to(a.device)
