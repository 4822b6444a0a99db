"""Canonical tensor layouts, written once.

Motion is always batch-first: ``(B, T, D)`` for one motion per row and ``(B, K, T, D)`` for K
samples per row.  ``D`` is the modelled pose dimension (e.g. 72 for SMPL axis-angle, 60 for the
BABEL subset).  Time indices into a future are 0-based: future frame ``t`` is the ``t + 1``-th
frame after the last history frame.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch
from torch import Tensor


@dataclass(frozen=True)
class MotionBatch:
    """One training/validation batch, as produced by the weakly-supervised sampler.

    Rows are grouped per history: the ground-truth continuation first, then its pseudo-transition
    futures, then an optional real-transition sequence (see ``wat.data.training_sampler``).

    Attributes:
        history: ``(B, t_his, D)`` observed poses ``x_1..x_N``.
        future: ``(B, H, D)`` target future of horizon ``H``: ``T0`` unsupervised filler frames,
            the ``T`` real frames, then the last real pose repeated up to ``H``.
        mask: ``(B, H)`` 1.0 on supervised frames (the ``T`` real frames plus ``P`` padding
            frames), 0.0 elsewhere (the ``T0`` transition frames and the tail).
        end_index: ``(B,)`` int64 index into ``future`` of the last real frame (``T0 + T - 1``).
        t0: ``(B,)`` int64 number of unsupervised transition frames (0 for a true continuation).
        action: ``(B,)`` int64 action label of the future.
        history_action: ``(B,)`` int64 action label of the history.
    """

    history: Tensor
    future: Tensor
    mask: Tensor
    end_index: Tensor
    t0: Tensor
    action: Tensor
    history_action: Tensor

    @property
    def size(self) -> int:
        """Number of rows ``B``."""
        return int(self.history.shape[0])

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> MotionBatch:
        """Move float fields to ``dtype``/``device`` and integer fields to ``device``."""
        out = {}
        for f in fields(self):
            v: Tensor = getattr(self, f.name)
            if v.is_floating_point():
                out[f.name] = v.to(device=device, dtype=dtype)
            else:
                out[f.name] = v.to(device=device)
        return MotionBatch(**out)

    @staticmethod
    def from_numpy(arrays: dict[str, np.ndarray], dtype: torch.dtype = torch.float32) -> MotionBatch:
        """Build a batch from the numpy arrays of the sampler (same field names)."""
        conv = {}
        for f in fields(MotionBatch):
            a = arrays[f.name]
            t = torch.from_numpy(np.ascontiguousarray(a))
            conv[f.name] = t.to(dtype) if t.is_floating_point() else t.long()
        return MotionBatch(**conv)
