"""Variance-based stop criterion for variable-length prediction (paper Sec. 3.3, eq. 8).

The official evaluation (``get_stop_sign``; ``docs/official-code.md``, "Evaluation: stop criterion")
differs from the paper's notation in three details that this module reproduces exactly:

* it runs on the *full* timeline ``S = [X; Ŷ]`` (history included), frames ``j = 0 .. T-1``;
* the window ``W_j`` is clipped at the end (frames ``min(j + q, T - 1)``, ``q = 0 .. Q-1``), so every
  frame, including the last ``Q - 1``, has a value ``v_j``;
* ``min_len`` is counted on the full timeline (history included): frame ``j`` is a candidate only if
  ``j >= min_len - 1``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

__all__ = ["calibrate_threshold", "end_errors", "stop_lengths", "stop_frames", "threshold_grid", "window_variance"]

_ROWS = 4


def window_variance(motion: Tensor, window: int) -> Tensor:
    """Per-frame window spread ``v_j`` of eq. 8 (official variant, end-clipped windows).

    ``v_j = (1/Q) Σ_{s ∈ W_j} ||s − mean(W_j)||₂`` with ``W_j = {S_min(j+q, T−1) : q = 0..Q−1}``.

    Args:
        motion: ``(B, T, D)`` full motion (history followed by the prediction).
        window: ``Q >= 1``, number of frames per window.

    Returns:
        ``(B, T)`` tensor of ``v_j`` in the dtype of ``motion``.
    """
    if motion.dim() != 3:
        raise ValueError(f"motion must be (B, T, D), got shape {tuple(motion.shape)}")
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    if motion.shape[0] > _ROWS:  # a few rows at a time keep the working set in cache (3x faster, same values)
        return torch.cat([window_variance(motion[i : i + _ROWS], window) for i in range(0, motion.shape[0], _ROWS)])
    t = motion.shape[1]
    ar = torch.arange(t, device=motion.device)
    # Loops over the Q window offsets only (never over frames): O(B·T·D) memory instead of O(B·T·Q·D).
    idx = [(ar + q).clamp_(max=t - 1) for q in range(window)]
    mean = torch.zeros_like(motion)
    for i in idx:
        mean += motion[:, i]
    mean /= window
    acc = torch.zeros(motion.shape[:2], dtype=motion.dtype, device=motion.device)
    for i in idx:
        acc += torch.linalg.vector_norm(motion[:, i] - mean, dim=-1)
    return acc / window


def stop_frames(motion: Tensor, window: int, threshold: float, min_len: int) -> Tensor:
    """Stop frame of each motion, variance-based criterion of eq. 8 as the official code computes it.

    The candidates are the frames ``j`` with ``v_j < threshold`` (``v_j`` from :func:`window_variance`)
    and ``j >= min_len − 1``; the stop frame is the smallest candidate, or ``T − 1`` when there is
    none (official: argmax of ``candidate · [T, T−1, …, 1]``, falling back to the last frame).

    Args:
        motion: ``(B, T, D)`` full motion, history included (index 0 is the first history frame).
        window: ``Q`` (official ``stop_fn``, 5).
        threshold: ``δ`` (GRAB 0.015, NTU 0.025, HumanAct12 0.01, BABEL 0.025 in the official runs).
        min_len: minimum *total* length (history included); frames ``j < min_len − 1`` never stop.

    Returns:
        ``(B,)`` int64 stop frame index ``j*`` on the full timeline, in ``[0, T − 1]``.
    """
    v = window_variance(motion, window)
    t = motion.shape[1]
    j = torch.arange(t, device=motion.device)
    cand = (v < threshold) & (j >= min_len - 1)
    last = torch.full_like(j, t - 1)
    return torch.where(cand, j, last).min(dim=1).values.to(torch.int64)


def stop_lengths(stop: Tensor, t_his: int) -> Tensor:
    """Number of predicted future frames kept, the stop frame included (official ``get_stop_sign``).

    Args:
        stop: ``(...)`` int stop frame indices on the full timeline (from :func:`stop_frames`).
        t_his: number of history frames at the start of the timeline.

    Returns:
        ``(...)`` int64 future lengths ``ℓ = j* − t_his + 1``.
    """
    return stop.to(torch.int64) - t_his + 1


def end_errors(motion: Tensor, end: Tensor, window: int, threshold: float, min_len: int) -> Tensor:
    """Signed error of eq. 8 on motions whose true end is known: ``j* − end`` (the GT oracle of the stop).

    The ground truth passes its own protocol when its stop frame is its recorded last frame: a GT
    sequence followed by static frames (what a perfect prediction is) should stop at ``end``, neither
    inside the motion (negative: a hold or a slow settle below δ) nor after it (positive cannot happen
    once ``window`` static frames follow: their ``v_j`` is 0).

    Args:
        motion: ``(B, T, D)`` full timeline, each row its sequence followed by its last pose repeated
            (at least ``window`` static frames after ``end``).
        end: ``(B,)`` int index of each row's recorded last frame.
        window, threshold, min_len: as :func:`stop_frames`.

    Returns:
        ``(B,)`` int64 ``stop_frames(...) − end``.
    """
    return stop_frames(motion, window, threshold, min_len) - end.to(torch.int64)


def threshold_grid() -> np.ndarray:
    """The candidate ``δ`` of :func:`calibrate_threshold`: 129 values, geometric from 1e-4 to 1 (32 per decade)."""
    return np.geomspace(1e-4, 1.0, 129)


def calibrate_threshold(motion: Tensor, end: Tensor, window: int, min_len: int, grid: np.ndarray,
                        tolerance: int) -> tuple[float, float]:
    """The ``δ`` of ``grid`` whose eq.-8 stop lands nearest the recorded ends (``dataset.stop.threshold: auto``).

    Maximises the share of rows with ``|j* − end| <= tolerance``; ties go to the smallest mean
    ``|j* − end|``, then to the larger ``δ`` (the stop is then least sensitive to sensor noise).
    Run on the *training* GT only (the test split is for final numbers).

    Args:
        motion, end: as :func:`end_errors`.
        window, min_len: as :func:`stop_frames`.
        grid: ``(G,)`` candidate thresholds (e.g. :func:`threshold_grid`).
        tolerance: frames either side of ``end`` that count as a correct stop.

    Returns:
        ``(δ, share)``: the chosen threshold and its share of rows within ``tolerance``.
    """
    v = window_variance(motion, window)  # (B, T), computed once for every candidate
    t = motion.shape[1]
    j = torch.arange(t, device=motion.device)
    allowed = j >= min_len - 1  # (T,)
    best: tuple[float, float, float] | None = None  # (share, -mean |err|, δ)
    for delta in grid.tolist():
        cand = (v < delta) & allowed
        stop = torch.where(cand, j, torch.full_like(j, t - 1)).min(dim=1).values
        err = (stop - end.to(torch.int64)).abs().double()
        key = (float((err <= tolerance).double().mean()), -float(err.mean()), float(delta))
        if best is None or key > best:
            best = key
    assert best is not None, "empty grid"
    return best[2], best[0]
