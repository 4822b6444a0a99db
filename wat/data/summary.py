"""Dataset statistics: a Table-1-style row plus the properties the paper's effects depend on.

``summarize`` reports, for a train/test pair of :class:`MotionDataset`:

* the Table 1 columns: motion length range, train/test counts, transition sequences, actions;
* **history informativeness**: accuracy of a nearest-centroid classifier that sees only the
  history (last pose and mean velocity of the first ``t_his`` frames), trained on train and scored on
  test, next to chance — informative but not perfect is what real data looks like;
* **transition gap**: median distance between a history's last pose and the nearest opening frame of
  sequences of *other* actions vs the *same* action, and the resulting ``T0`` distribution;
* **length spread**: per-action min/median/max and the max/min ratio;
* **the GT oracle of the stop** (:func:`stop_oracle`): eq. 8 with the dataset's window, δ and ``min_len``
  on every GT sequence followed by static frames (a perfect prediction): the share stopped within
  ±``STOP_TOLERANCE`` frames of its recorded end and the mean signed error (``python -m wat.oracle`` adds
  the evaluation classifier's reading);
* **smoothness**: 99th percentile and max of the per-frame pose change (a physical speed limit);
* **transition coverage**: ordered action pairs with real transitions, of all ``A(A-1)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from wat.data.candidates import nearest_frame_distances
from wat.data.dataset import MotionDataset
from wat.data.loading import STOP_TOLERANCE, oracle_timeline
from wat.data.training_sampler import resolve_step, transition_length
from wat.metrics.stop import end_errors


def _history_features(dataset: MotionDataset) -> tuple[np.ndarray, np.ndarray]:
    feats, labels = [], []
    for ai, a in enumerate(dataset.actions):
        for s in dataset.sequences[a]:
            h = s[: dataset.t_his]
            feats.append(np.concatenate([h[-1], (h[-1] - h[0]) / max(dataset.t_his - 1, 1)]))
            labels.append(ai)
    return np.stack(feats), np.array(labels)


def history_centroid_accuracy(train: MotionDataset, test: MotionDataset) -> float:
    """Test accuracy (%) of a nearest-centroid classifier on standardised history features."""
    xtr, ytr = _history_features(train)
    xte, yte = _history_features(test)
    mu, sd = xtr.mean(0), xtr.std(0) + 1e-6
    xtr, xte = (xtr - mu) / sd, (xte - mu) / sd
    cents = np.stack([xtr[ytr == k].mean(0) for k in range(len(train.actions))])
    pred = np.argmin(((xte[:, None] - cents[None]) ** 2).sum(-1), axis=1)
    return float((pred == yte).mean() * 100)


def table1_statistics(train: MotionDataset, test: MotionDataset) -> dict[str, float]:
    """Table-1 numbers: length range (frames), sequences per split, transitions, transition pairs, actions.

    Every run logs them as metrics (``data_*``), and ``reports`` builds Table 1 from them.
    """
    lengths = np.concatenate([*train.lengths().values(), *test.lengths().values()])
    pairs = {(t.acts[0], t.acts[-1]) for t in train.transitions}
    return {"data_len_min": float(lengths.min()), "data_len_max": float(lengths.max()), "data_train": float(len(train)),
            "data_test": float(len(test)), "data_transitions": float(len(train.transitions)),
            "data_transition_pairs": float(len(pairs)), "data_actions": float(len(train.actions))}


def stop_oracle(dataset: MotionDataset, data_cfg: Mapping[str, Any]) -> dict[str, Any]:
    """Eq. 8 on the GT sequences of ``dataset`` followed by static frames up to the evaluation timeline.

    A perfect prediction is the GT future and then stillness; the protocol measures what it claims only if
    such a prediction is stopped where its motion ends (:func:`wat.metrics.stop.end_errors`, the dataset's
    ``stop.window``, ``stop.threshold`` (a number) and ``min_len``).

    Returns:
        ``n``, ``within`` (share with ``|j* − end| <= STOP_TOLERANCE``), ``mean_error`` (mean ``j* − end``,
        frames; negative: stopped inside the motion), ``early`` (share with ``j* − end < −STOP_TOLERANCE``),
        ``min_error``, ``mean_future`` (mean recorded future length ``T − t_his``), ``mean_stopped_future``
        (mean ``j* − t_his + 1``) and ``worst``: the action with the most early stops and their count.
    """
    motion, end, _ = oracle_timeline(dataset, data_cfg)
    stop = data_cfg["stop"]
    err = end_errors(motion, end, int(stop["window"]), float(stop["threshold"]), int(data_cfg["min_len"])).numpy()
    labels = np.concatenate([[a] * len(dataset.sequences[a]) for a in dataset.actions])
    early = err < -STOP_TOLERANCE
    per_action = {a: int(early[labels == a].sum()) for a in dataset.actions}
    worst = max(per_action, key=lambda a: per_action[a])
    future = end.numpy() - dataset.t_his + 1
    return {"n": int(len(err)), "within": float(np.mean(np.abs(err) <= STOP_TOLERANCE)),
            "mean_error": float(err.mean()), "early": float(early.mean()), "min_error": int(err.min()),
            "mean_future": float(future.mean()), "mean_stopped_future": float(np.mean(future + err)),
            "worst": {"action": worst, "early": per_action[worst]}}


def summarize(train: MotionDataset, test: MotionDataset, *, window_fraction: float, window_min: int,
              step: float | str, step_quantile: float, max_t0: int, data_cfg: Mapping[str, Any]) -> dict[str, Any]:
    """Statistics of a dataset (see the module docstring; ``data_cfg``: its config node, for the stop oracle).
    All values are plain Python types."""
    t1 = table1_statistics(train, test)
    tr_len, te_len = train.lengths(), test.lengths()
    per_action = {}
    for a in train.actions:
        la = np.concatenate([tr_len[a], te_len[a]])
        per_action[a] = {"min": int(la.min()), "median": float(np.median(la)), "max": int(la.max()),
                         "ratio": round(float(la.max() / la.min()), 2)}
    step_v = resolve_step(step, train.raw, step_quantile)
    same, other, t0s = [], [], []
    for a in test.actions:
        last = np.stack([s[test.t_his - 1] for s in test.raw[a]])
        for b in train.actions:
            d = nearest_frame_distances(last.astype(np.float64), train.raw[b], window_fraction, window_min)
            dmin = d.min(axis=1)
            (same if a == b else other).extend(dmin.tolist())
            if a != b:
                t0s.extend(transition_length(x, step_v, max_t0) for x in dmin)
    all_seqs = [s for seqs in train.sequences.values() for s in seqs]
    disp = np.concatenate([np.linalg.norm(np.diff(s, axis=0), axis=1) for s in all_seqs])
    oracle = {split: stop_oracle(d, data_cfg) for split, d in (("train", train), ("test", test))}
    n_pairs = len(train.actions) * (len(train.actions) - 1)
    t0 = np.array(t0s)
    return {
        "actions": int(t1["data_actions"]),
        "motion_len": f"{int(t1['data_len_min'])}-{int(t1['data_len_max'])}",
        "train": int(t1["data_train"]),
        "test": int(t1["data_test"]),
        "transitions": int(t1["data_transitions"]),
        "transition_pairs": f"{int(t1['data_transition_pairs'])}/{n_pairs}",
        "history_centroid_acc": round(history_centroid_accuracy(train, test), 1),
        "chance_acc": round(100.0 / len(train.actions), 1),
        "last_pose_to_other_action_median": round(float(np.median(other)), 3) if other else None,
        "last_pose_to_same_action_median": round(float(np.median(same)), 3),
        "step": round(step_v, 4),
        "t0_mean": round(float(t0.mean()), 2) if t0.size else None,
        "t0_capped_share": round(float((t0 >= max_t0).mean()), 3) if t0.size else None,
        "length_ratio_median": round(float(np.median([v["ratio"] for v in per_action.values()])), 2),
        "gt_stop_within": {k: round(v["within"], 3) for k, v in oracle.items()},
        "gt_stop_mean_error": {k: round(v["mean_error"], 2) for k, v in oracle.items()},
        "frame_speed_p99": round(float(np.quantile(disp, 0.99)), 4),
        "frame_speed_max": round(float(disp.max()), 4),
        "per_action_length": per_action,
    }


def table1_row(name: str, stats: dict[str, Any]) -> str:
    """One Markdown row: dataset | motion len. | train | test | transi. | action."""
    return (f"| {name} | {stats['motion_len']} | {stats['train']} | {stats['test']} | "
            f"{stats['transitions']} ({stats['transition_pairs']} pairs) | {stats['actions']} |")
