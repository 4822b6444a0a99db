"""Reference (sanity) predictors: what the protocol gives when the answer is known or the label is ignored.

They run through exactly the evaluation protocol of the methods (``wat.evaluate``) and appear in Tables 2, 5
and 6 below the methods, marked as references and never ranked (``docs/baselines.md``, "Reference
predictors"). None of them learns (``learns = False``: the run builds it, hands it its splits through
:meth:`~wat.models.predictor.Predictor.attach` and evaluates it; no trainer, no checkpoint) and none has a
parameter, so the evaluation runs on the CPU (``wat.evaluate._device``).

* :class:`GTOracle`: for a test history, its own ground-truth future, ``K`` identical copies (``Div = 0`` by
  construction), whatever the requested label. It is the ceiling of the own-label Acc (``acc_own``) and the
  floor of the FIDs; the tables show its ``acc_own`` as its Acc.
* :class:`LabelBlind`: one future for every label, continued from the history alone (the last velocity damped
  to rest, or the last pose held). Its ``acc_other`` is what "Acc for the other labels" is worth when the label
  is ignored: about 0, or chance (``100 / #actions``) if the classifier reads the label from nothing.
* :class:`NearestNeighbour`: the training clip of the requested action whose opening is nearest to the
  history's last pose, joined as a pseudo transition (the weakly-supervised pairing of the training sampler,
  ``wat.data.training_sampler``, with no learning); ``K`` draws among the ``top_k`` nearest clips.

Every future is laid out as the training sampler lays out a row (:func:`wat.data.training_sampler.future_row`):
the real frames, then the last one repeated up to the horizon ``H`` (static frames).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from wat.data.candidates import nearest_frame_distances, opening_window
from wat.data.dataset import MotionDataset
from wat.data.training_sampler import future_row, nearest_frame, resolve_step, transition_length
from wat.errors import DataError
from wat.models.predictor import Predictor
from wat.types import MotionBatch

log = logging.getLogger("wat.reference")

CONTINUATIONS: tuple[str, ...] = ("damped_velocity", "hold")
"""The label-blind futures :class:`LabelBlind` offers."""


class _Reference(Predictor):
    """A predictor that is not trained (``learns``) and is a sanity row of the tables (``reference``)."""

    learns = False
    reference = True

    def loss(self, batch: MotionBatch, generator: torch.Generator | None) -> tuple[Tensor, dict[str, Tensor]]:
        """Not defined: a reference predictor is not trained (``Predictor.learns`` is False)."""
        raise TypeError(f"{type(self).__name__} is a reference predictor: it is not trained")


def _window_key(window: Tensor) -> bytes:
    """The exact bit pattern of a ``(t_his, D)`` window in its dtype (CPU), the oracle's lookup key."""
    return window.detach().cpu().contiguous().view(torch.uint8).numpy().tobytes()


class GTOracle(_Reference):
    """The history's own GT future, ``K`` identical copies, for every requested label.

    A history of the protocol is ``t_his`` frames from a random start in the first 10 % of an evaluated
    sequence (:func:`wat.evaluate.draw_histories`, :func:`wat.data.training_sampler.history_start`). The
    oracle indexes every such window of the attached splits named in ``splits``: start ``s`` of a sequence of
    ``T`` frames ranges over ``0 <= s < max(T // 10 - t_his, 1)``; the key is the window's exact values in the
    evaluation dtype (the window cast from the stored float32 frames as the protocol casts it), the value its
    GT future ``seq[s + t_his:]``. A history matching no window is an error (a history that is not one of the
    protocol's, e.g. a Table-4 chain step: ``wat.evaluate`` runs no chains for reference predictors).

    Args:
        splits: the attached splits whose histories are looked up (``[test, val]``: the evaluated ones; a
            split the run does not have, e.g. ``val`` with ``dataset.val=null``, is skipped).
    """

    def __init__(self, *, splits: Sequence[str]) -> None:
        super().__init__()
        self.splits = list(splits)
        self._windows: list[tuple[np.ndarray, int, int]] = []  # (sequence (T, D), start, t_his)
        self._index: dict[torch.dtype, dict[bytes, np.ndarray]] = {}

    def attach(self, splits: Mapping[str, MotionDataset]) -> None:
        """Index the history windows of the evaluated splits (their lookup tables are built per dtype)."""
        self._windows, self._index = [], {}
        for name in self.splits:
            dataset = splits.get(name)
            if dataset is None:
                continue
            t_his = dataset.t_his
            for a in dataset.actions:
                for seq in dataset.sequences[a]:
                    self._windows += [(seq, s, t_his) for s in range(max(len(seq) // 10 - t_his, 1))]
        if not self._windows:
            raise DataError(f"GT oracle: none of the splits {self.splits} was attached (got {sorted(splits)}); "
                            "set method.model.splits to evaluated splits")

    def _lookup(self, dtype: torch.dtype) -> dict[bytes, np.ndarray]:
        """Window key -> GT future ``(T, D)`` in ``dtype``; a window shared by sequences with different futures
        keeps the first and is counted in one warning."""
        if dtype not in self._index:
            index: dict[bytes, np.ndarray] = {}
            clashes = 0
            for seq, s, t_his in self._windows:
                key = _window_key(torch.from_numpy(seq[s : s + t_his]).to(dtype))
                future = seq[s + t_his :]
                if key in index:
                    clashes += not np.array_equal(index[key], future)
                    continue
                index[key] = future
            if clashes:
                log.warning("GT oracle: %d history windows are shared by sequences with different futures; "
                            "the first sequence's future is used", clashes)
            self._index[dtype] = index
        return self._index[dtype]

    def sample(self, history: Tensor, action: Tensor, k: int, horizon: int, generator: torch.Generator | None
               ) -> Tensor:
        """``Y[b, i] = [y_1 .. y_T, y_T, ..., y_T]`` (``H`` frames) for every ``i < K`` and every label, where
        ``y_1 .. y_T`` is the GT future of history ``b`` (its first ``H`` frames); ``action`` and ``generator``
        are not used."""
        if not self._windows:
            raise DataError("GT oracle: no split attached; Predictor.attach must be called before sampling")
        index = self._lookup(history.dtype)
        b, _, d = history.shape
        out = np.empty((b, horizon, d), dtype=np.float32)  # (B, H, D)
        for i in range(b):
            future = index.get(_window_key(history[i]))
            if future is None:
                raise DataError(f"GT oracle: history row {i} matches no history window of the splits "
                                f"{self.splits} in {history.dtype}; the oracle predicts the protocol's own test "
                                "histories only")
            out[i] = future_row(future[:horizon], 0, horizon, 0)[0]
        y = torch.from_numpy(out).to(device=history.device, dtype=history.dtype)  # (B, H, D)
        return y[:, None].expand(-1, k, -1, -1).contiguous()  # (B, K, H, D)


class LabelBlind(_Reference):
    """One future per history, the same for every label and every sample: the motion continued, label-blind.

    With ``x_N`` the last history pose and ``v = x_N - x_{N-1}`` its last velocity (0 for a one-frame history):

    * ``damped_velocity``: ``y_t = x_N + v * sum_{s=1..t} decay^s = x_N + v * decay (1 - decay^t) / (1 - decay)``,
      the velocity decaying geometrically to rest (``|y_t - y_{t-1}| = decay^t |v|``; the body comes to rest
      at ``x_N + v * decay / (1 - decay)``);
    * ``hold``: ``y_t = x_N`` (the last pose held; ``damped_velocity`` with ``decay = 0``).

    Args:
        continuation: one of :data:`CONTINUATIONS`.
        decay: the per-frame velocity factor of ``damped_velocity``, in ``[0, 1)`` (unused by ``hold``).
    """

    def __init__(self, *, continuation: str, decay: float) -> None:
        super().__init__()
        if continuation not in CONTINUATIONS:
            raise DataError(f"method.model.continuation: {continuation!r} is not one of {list(CONTINUATIONS)}")
        if not 0.0 <= decay < 1.0:
            raise DataError(f"method.model.decay: {decay} is not in [0, 1)")
        self.continuation = continuation
        self.decay = float(decay) if continuation == "damped_velocity" else 0.0

    def sample(self, history: Tensor, action: Tensor, k: int, horizon: int, generator: torch.Generator | None
               ) -> Tensor:
        """The continuation of the class docstring, ``K`` copies; ``action`` and ``generator`` are not used."""
        x_last = history[:, -1]  # (B, D)
        v = x_last - history[:, -2] if history.shape[1] > 1 else torch.zeros_like(x_last)  # (B, D)
        t = torch.arange(1, horizon + 1, device=history.device, dtype=history.dtype)  # (H,)
        gain = torch.cumsum(self.decay ** t, 0)  # (H,): sum_{s<=t} decay^s (0 for hold)
        y = x_last[:, None] + gain[None, :, None] * v[:, None]  # (B, H, D)
        return y[:, None].expand(-1, k, -1, -1).contiguous()  # (B, K, H, D)


class NearestNeighbour(_Reference):
    """A training clip of the requested action joined to the history as a pseudo transition, without learning.

    For history ``X`` (last pose ``x_N``) and requested action ``a``, every training sequence ``c`` of ``a`` is
    ranked by the distance of its opening to ``x_N``,
    ``d(c) = min_{j < W(c)} ||c_j - x_N||`` with ``W(c)`` the opening window of ``data_cand``
    (:func:`wat.data.candidates.nearest_frame_distances`, :func:`~wat.data.candidates.opening_window`), and the
    ``top_k`` nearest are the candidates. Each of the ``K`` samples draws one candidate uniformly (with
    replacement, from ``generator``) and lays it out as the training sampler lays out a pseudo transition:
    trimmed to start at its nearest opening frame ``j`` (:func:`~wat.data.training_sampler.nearest_frame`),
    after ``T0 = min(floor(d / step) + 1, max_t0)`` transition frames
    (:func:`~wat.data.training_sampler.transition_length`; ``step`` resolved from the training data as the
    sampler resolves it), then its last frame held (:func:`~wat.data.training_sampler.future_row`); a clip
    longer than ``H - T0`` frames is cut there. The search runs on the modelled poses (the history's space;
    the sampler's stored poses are the same unless ``dataset.feature_index`` selects dimensions).

    Args:
        top_k: candidates drawn from per (history, label).
        step: the transition speed (a float, or ``auto``: :func:`wat.data.training_sampler.estimate_step`).
        step_quantile: the quantile of the ``auto`` estimator.
        max_t0: cap on ``T0``.
        window_fraction: opening window, fraction of the clip.
        window_min: opening window lower bound in frames.
    """

    def __init__(self, *, top_k: int, step: float | str, step_quantile: float, max_t0: int, window_fraction: float,
                 window_min: int) -> None:
        super().__init__()
        if top_k < 1:
            raise DataError(f"method.model.top_k: {top_k} must be at least 1")
        self.top_k = int(top_k)
        self.step_setting = step
        self.step_quantile = float(step_quantile)
        self.max_t0 = int(max_t0)
        self.window_fraction = float(window_fraction)
        self.window_min = int(window_min)
        self.step: float | None = None
        self.clips: list[list[np.ndarray]] = []  # per action label: the training sequences (T, D)

    def attach(self, splits: Mapping[str, MotionDataset]) -> None:
        """Read the training split's clips and resolve ``step`` on them."""
        train = splits["train"]
        self.clips = [train.sequences[a] for a in train.actions]
        self.step = resolve_step(self.step_setting, train.sequences, self.step_quantile)
        if self.step <= 0:
            raise DataError(f"method.model.step must be positive, got {self.step}")

    def sample(self, history: Tensor, action: Tensor, k: int, horizon: int, generator: torch.Generator | None
               ) -> Tensor:
        """The pseudo transitions of the class docstring; ``generator`` draws the candidates (``(B, K)``
        indices, label by label in increasing order)."""
        if self.step is None:
            raise DataError("nearest neighbour: no training split attached; Predictor.attach must be called first")
        b, _, d = history.shape
        x_last = history[:, -1].detach().cpu().double().numpy()  # (B, D)
        labels = action.detach().cpu().numpy()
        out = np.empty((b, k, horizon, d), dtype=np.float32)  # (B, K, H, D)
        dev = generator.device if generator is not None else torch.device("cpu")
        for a in np.unique(labels):
            rows = np.flatnonzero(labels == a)
            clips = self.clips[int(a)]
            dist = nearest_frame_distances(x_last[rows], clips, self.window_fraction, self.window_min)  # (R, n)
            near = np.argsort(dist, axis=1, kind="stable")[:, : self.top_k]  # (R, k'), nearest first
            picks = torch.randint(near.shape[1], (len(rows), k), generator=generator, device=dev).cpu().numpy()
            for r, row in enumerate(rows):
                for i in range(k):
                    clip = clips[int(near[r, picks[r, i]])]
                    window = opening_window(len(clip), self.window_fraction, self.window_min)
                    j, dj = nearest_frame(clip, x_last[row], window)
                    t0 = min(transition_length(dj, self.step, self.max_t0), horizon - 1)
                    out[row, i] = future_row(clip[j:][: horizon - t0], t0, horizon, 0)[0]
        return torch.from_numpy(out).to(device=history.device, dtype=history.dtype)
