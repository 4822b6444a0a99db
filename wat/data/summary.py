"""Dataset statistics: a Table-1-style row plus the properties the paper's effects depend on.

``summarize`` reports, for a train/test pair of :class:`MotionDataset`:

* the Table 1 columns: motion length range, train/test counts, transition sequences, actions;
* **history informativeness**: accuracy of a nearest-centroid classifier that sees only the
  history (last pose and mean velocity of the first ``t_his`` frames), trained on train and scored on
  test, next to chance — informative but not perfect is what real data looks like;
* **transition gap**: median distance between a history's last pose and the nearest opening frame of
  sequences of *other* actions vs the *same* action, and the resulting ``T0`` distribution;
* **length spread**: per-action min/median/max and the max/min ratio;
* **settling**: share of sequences whose last ``window`` frames pass the variance stop test of eq. 8
  (``v < threshold``, the dataset's own stop threshold), i.e. where the stop criterion applies;
* **smoothness**: 99th percentile and max of the per-frame pose change (a physical speed limit);
* **transition coverage**: ordered action pairs with real transitions, of all ``A(A-1)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from wat.data.candidates import nearest_frame_distances
from wat.data.dataset import MotionDataset
from wat.data.training_sampler import resolve_step, transition_length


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


def summarize(train: MotionDataset, test: MotionDataset, *, window_fraction: float, window_min: int,
              step: float | str, step_quantile: float, max_t0: int, stop_window: int,
              stop_threshold: float) -> dict[str, Any]:
    """Statistics of a dataset (see the module docstring). All values are plain Python types."""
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
    tails = [s[-stop_window:] for s in all_seqs]
    settled = np.mean([np.linalg.norm(t - t.mean(0), axis=1).mean() < stop_threshold for t in tails])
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
        "settled_share": round(float(settled), 3),
        "frame_speed_p99": round(float(np.quantile(disp, 0.99)), 4),
        "frame_speed_max": round(float(disp.max()), 4),
        "per_action_length": per_action,
    }


def table1_row(name: str, stats: dict[str, Any]) -> str:
    """One Markdown row: dataset | motion len. | train | test | transi. | action."""
    return (f"| {name} | {stats['motion_len']} | {stats['train']} | {stats['test']} | "
            f"{stats['transitions']} ({stats['transition_pairs']} pairs) | {stats['actions']} |")
