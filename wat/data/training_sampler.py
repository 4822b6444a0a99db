"""The weakly-supervised training sampler (paper Sec. 3.2–3.3; ``docs/official-code.md``, "Training sampler").

A batch holds, per drawn history ``X`` (``t_his`` frames from the start region of a sequence):

1. the true continuation (``T0 = 0``), supervised on its ``T`` real frames plus ``P`` padding
   frames that repeat its last pose (paper eq. 7);
2. pseudo-transition futures ``Y'`` from candidate sequences (``data_cand``) of other (or the same)
   actions: the candidate is trimmed to start at its frame nearest to ``x_N`` within its opening
   window, ``T0 = min(floor(||x_N - y'_1|| / step) + 1, max_t0)`` unsupervised transition frames
   are inserted before it (filled with ``y'_1``; the mask is 0 there), then ``T`` supervised frames
   and ``P`` padding frames;
3. optionally (gt-transi) a real transition sequence as an extra row: history = the ``t_his``
   frames before the transition, future = transition + next action, all supervised.

All randomness comes from the ``numpy.random.Generator`` passed in; the same seed gives the same
batches. ``step`` (the paper's ``1/k``) is estimated from the training data when configured as
``auto`` (:func:`estimate_step`) — the official code hard-codes 0.08.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wat.data.candidates import opening_window
from wat.data.dataset import MotionDataset, TransitionSequence
from wat.types import MotionBatch


def estimate_step(sequences: dict[str, list[np.ndarray]], quantile: float) -> float:
    """Estimate the transition speed ``step`` (pose distance covered per frame) from training data.

    The estimator: the ``quantile`` of the frame-to-frame pose displacement ``||y_{t+1} - y_t||_2``
    over all frames of all training sequences in which the body moves (displacement above 1 % of the
    largest one, so the static settled tails do not drag it down). A transition is assumed to move
    at the pace of brisk natural motion of the same data; ``T0 = floor(d / step) + 1`` then counts
    how many such frames a gap ``d`` needs.

    Args:
        sequences: action -> list of ``(T, D)`` sequences (the space the nearest-frame search uses).
        quantile: in (0, 1), e.g. 0.9.

    Returns:
        ``step`` > 0.
    """
    if not 0.0 < quantile < 1.0:
        raise ValueError(f"dataset.sampler.step_quantile must be in (0, 1), got {quantile}")
    disp = np.concatenate([np.linalg.norm(np.diff(s, axis=0), axis=1) for seqs in sequences.values() for s in seqs])
    moving = disp[disp > 0.01 * disp.max()]
    return float(np.quantile(moving if moving.size else disp, quantile))


def resolve_step(step: float | str, sequences: dict[str, list[np.ndarray]], quantile: float) -> float:
    """The transition speed a config asks for: ``step`` itself, or :func:`estimate_step` when it is ``auto``."""
    return estimate_step(sequences, quantile) if step == "auto" else float(step)


def nearest_frame(candidate: np.ndarray, pose: np.ndarray, window: int) -> tuple[int, float]:
    """Index and distance of the frame of ``candidate[:window]`` nearest to ``pose`` (first on ties).

    Args:
        candidate: ``(T, D)``.
        pose: ``(D,)``.
        window: number of opening frames searched.

    Returns:
        ``(j, d)`` with ``d = ||candidate[j] - pose||``.
    """
    d = np.linalg.norm(candidate[:window] - pose[None], axis=1)
    j = int(np.argmin(d))
    return j, float(d[j])


def transition_length(distance: float, step: float, max_t0: int) -> int:
    """``T0 = min(floor(distance / step) + 1, max_t0)`` (official form; paper: ``floor(k * d)``, k = 1/step)."""
    return int(min(int(distance // step) + 1, max_t0))


def history_start(length: int, t_his: int, rng: np.random.Generator) -> int:
    """The official random start of a history: a frame of the sequence's first 10 %, 0 when that is too short.

    Draws ``rng.integers(length // 10 - t_his)`` when ``length // 10 > t_his`` (and nothing otherwise).
    """
    return int(rng.integers(length // 10 - t_his)) if length // 10 > t_his else 0


def prediction_horizon(max_len: int, t_his: int, padding: int) -> int:
    """Frames every method predicts, ``H = max_len - t_his + padding``: the future of the longest sequence
    plus ``P = padding`` static frames (paper eq. 7). Training rows and evaluation samples have this length."""
    return max_len - t_his + padding


def future_row(frames: np.ndarray, t0: int, horizon: int, padding: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Lay out one future of the batch.

    Args:
        frames: ``(T, D)`` the supervised real frames (GT continuation or trimmed candidate).
        t0: unsupervised transition frames before them (filled with ``frames[0]``).
        horizon: ``H``.
        padding: ``P`` supervised static frames after the last real frame.

    Returns:
        ``future (H, D)``, ``mask (H,)`` and ``end_index`` (index of the last real frame).
    """
    n = len(frames)
    end = t0 + n
    if end > horizon:
        raise ValueError(f"future of {t0} + {n} frames does not fit the horizon {horizon}")
    future = np.empty((horizon, frames.shape[1]), dtype=np.float32)
    future[:t0] = frames[0]
    future[t0:end] = frames
    future[end:] = frames[-1]
    mask = np.zeros(horizon, dtype=np.float32)
    mask[t0 : min(end + padding, horizon)] = 1.0
    return future, mask, end - 1


@dataclass
class _Row:
    history: np.ndarray
    future: np.ndarray
    mask: np.ndarray
    end_index: int
    t0: int
    action: int
    history_action: int


class TrainingSampler:
    """Draws weakly-supervised training batches from a :class:`MotionDataset`.

    Args:
        dataset: the split to sample from.
        padding: ``P`` static supervised frames after each motion's end (0 = the "w/o padding" row).
        weakly_sup: add pseudo-transition futures (False = the "w/o weakly-sup" row).
        gt_transi: add real transition sequences from ``dataset.transitions``.
        gt_transi_prob: probability per history of appending one real transition (official 0.3).
        pairs_per_history: ``one`` (official GRAB/NTU: one action tried per history) or ``all``
            (official BABEL: every action tried, first success each).
        retry_other_actions: with ``one``, move on to another action when all draws of the first one
            fail the length test (the official code does not: its unconditional ``break``).
        action_with_replacement: with ``one``, the tried action is drawn with replacement from all
            actions, so it may be the history's own (official).
        candidate_top_k: only the best ``k`` candidates are drawn from (official BABEL 5); None = all.
        candidate_draws: draws per action (official 10 GRAB/NTU, 5 BABEL).
        draw_with_replacement: candidate draws with replacement (GRAB, BABEL) or distinct (NTU).
        length_check: ``sequence`` (reject if ``T_c + T0 + t_his > max_len``, GRAB/NTU) or ``horizon``
            (reject if ``T_c + T0 > H``, BABEL).
        step: transition speed; a float, or ``auto`` to estimate it with :func:`estimate_step`.
        step_quantile: quantile used by the ``auto`` estimator.
        max_t0: cap on ``T0`` (official 25).
        window_fraction: nearest-frame search window, fraction of the candidate (official 0.1).
        window_min: nearest-frame search window lower bound in frames (official 25; BABEL 10).
        random_start: start the history at a random frame of the first 10 % (official) or at 0.
        max_len: the dataset's ``max_len`` (the horizon is ``max_len - t_his + padding``).
    """

    def __init__(self, dataset: MotionDataset, *, padding: int, weakly_sup: bool, gt_transi: bool,
                 gt_transi_prob: float, pairs_per_history: str, retry_other_actions: bool,
                 action_with_replacement: bool, candidate_top_k: int | None, candidate_draws: int,
                 draw_with_replacement: bool, length_check: str, step: float | str, step_quantile: float,
                 max_t0: int, window_fraction: float, window_min: int, random_start: bool, max_len: int) -> None:
        if pairs_per_history not in ("one", "all"):
            raise ValueError(f"dataset.sampler.pairs_per_history must be 'one' or 'all', got {pairs_per_history!r}")
        if length_check not in ("sequence", "horizon"):
            raise ValueError(f"dataset.sampler.length_check must be 'sequence' or 'horizon', got {length_check!r}")
        if gt_transi and not dataset.transitions:
            raise ValueError(f"gt_transi is on but {dataset.path} has no transition sequences; "
                             "set dataset.transition_file or turn dataset.sampler.gt_transi off")
        self.dataset = dataset
        self.t_his = dataset.t_his
        self.max_len = max_len
        self.padding = padding
        self.horizon = prediction_horizon(max_len, dataset.t_his, padding)
        self.weakly_sup = weakly_sup
        self.gt_transi = gt_transi
        self.gt_transi_prob = gt_transi_prob
        self.pairs = pairs_per_history
        self.retry = retry_other_actions
        self.action_with_replacement = action_with_replacement
        self.top_k = candidate_top_k
        self.draws = candidate_draws
        self.draw_repl = draw_with_replacement
        self.length_check = length_check
        self.step = resolve_step(step, dataset.raw, step_quantile)
        if self.step <= 0:
            raise ValueError(f"dataset.sampler.step must be positive, got {self.step}")
        self.max_t0 = max_t0
        self.window_fraction = window_fraction
        self.window_min = window_min
        self.random_start = random_start
        self.actions = dataset.actions
        usable = [t for t in dataset.transitions
                  if t.frame_split[1] >= self.t_his and len(t.poses) - t.frame_split[1] <= self.horizon]
        self.transitions: list[TransitionSequence] = usable

    # -- one history ----------------------------------------------------------------------------
    def _history(self, rng: np.random.Generator, ai: int) -> tuple[int, int, np.ndarray, np.ndarray]:
        a = self.actions[ai]
        idx = int(rng.integers(len(self.dataset.sequences[a])))
        seq, raw = self.dataset.sequences[a][idx], self.dataset.raw[a][idx]
        n = len(seq)
        start = history_start(n, self.t_his, rng) if self.random_start else 0
        return idx, start, seq[start:], raw[start:]

    def _fits(self, n_cand: int, t0: int) -> bool:
        if self.length_check == "sequence":
            return n_cand + t0 + self.t_his <= self.max_len
        return n_cand + t0 <= self.horizon

    def _try_action(self, rng: np.random.Generator, key: str, bi: int, x_last_raw: np.ndarray) -> tuple | None:
        b = self.actions[bi]
        cand = self.dataset.candidates[key][b]
        if self.top_k is not None:
            cand = cand[: self.top_k]
        if cand.size == 0:
            return None
        if self.draw_repl:
            picks = rng.choice(cand, size=self.draws, replace=True)
        else:
            picks = rng.choice(cand, size=min(self.draws, cand.size), replace=False)
        for c in picks:
            raw = self.dataset.raw[b][int(c)]
            j, d = nearest_frame(raw, x_last_raw, opening_window(len(raw), self.window_fraction, self.window_min))
            t0 = transition_length(d, self.step, self.max_t0)
            frames = self.dataset.sequences[b][int(c)][j:]
            if self._fits(len(frames), t0):
                return frames, t0
        return None

    def _rows_for_history(self, rng: np.random.Generator) -> list[_Row]:
        ai = int(rng.integers(len(self.actions)))
        idx, _, seq, raw = self._history(rng, ai)
        hist, x_last_raw = seq[: self.t_his], raw[self.t_his - 1]
        fut, mask, end = future_row(seq[self.t_his :], 0, self.horizon, self.padding)
        rows = [_Row(hist, fut, mask, end, 0, ai, ai)]
        key = f"{self.actions[ai]}_{idx}"
        if self.weakly_sup:
            if self.pairs == "all":
                order = list(range(len(self.actions)))
            elif self.action_with_replacement:
                order = [int(i) for i in rng.choice(len(self.actions), size=len(self.actions), replace=True)]
            else:
                order = [int(i) for i in rng.permutation(len(self.actions))]
            for bi in order:
                # official "one": only the first action with a non-empty candidate list is tried
                if self.pairs == "one" and not self.retry and self.dataset.candidates[key][self.actions[bi]].size == 0:
                    continue
                got = self._try_action(rng, key, bi, x_last_raw)
                if got is not None:
                    frames, t0 = got
                    f, m, e = future_row(frames, t0, self.horizon, self.padding)
                    rows.append(_Row(hist, f, m, e, t0, bi, ai))
                if self.pairs == "one" and (got is not None or not self.retry):
                    break
        if self.gt_transi and self.transitions and rng.random() < self.gt_transi_prob:
            tr = self.transitions[int(rng.integers(len(self.transitions)))]
            sf = tr.frame_split[1]
            f, m, e = future_row(tr.poses[sf:], 0, self.horizon, self.padding)
            rows.append(_Row(tr.poses[sf - self.t_his : sf], f, m, e, 0,
                             self.actions.index(tr.acts[-1]), self.actions.index(tr.acts[0])))
        return rows

    # -- batches --------------------------------------------------------------------------------
    def sample_arrays(self, n_histories: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Draw ``n_histories`` histories and return the stacked rows as numpy arrays.

        Returns:
            dict with the fields of :class:`wat.types.MotionBatch`: ``history (B', t_his, D)``,
            ``future (B', H, D)``, ``mask (B', H)``, ``end_index``, ``t0``, ``action``,
            ``history_action`` (``(B',)``), where ``B' >= n_histories`` counts all rows.
        """
        rows = [r for _ in range(n_histories) for r in self._rows_for_history(rng)]
        return {
            "history": np.stack([r.history for r in rows]),
            "future": np.stack([r.future for r in rows]),
            "mask": np.stack([r.mask for r in rows]),
            "end_index": np.array([r.end_index for r in rows], dtype=np.int64),
            "t0": np.array([r.t0 for r in rows], dtype=np.int64),
            "action": np.array([r.action for r in rows], dtype=np.int64),
            "history_action": np.array([r.history_action for r in rows], dtype=np.int64),
        }

    def sample(self, n_histories: int, rng: np.random.Generator) -> MotionBatch:
        """:meth:`sample_arrays` as a float32 :class:`MotionBatch`."""
        return MotionBatch.from_numpy(self.sample_arrays(n_histories, rng))
