"""Building ``data_cand``: for every sequence, candidate continuations from every action, best first.

``python -m wat.data.candidates IN.npz OUT.npz --t-his N`` adds ``data_cand`` to your own sequences:
``IN.npz`` holds ``data`` in the official layout (action -> list of ``(T, D)`` arrays, or of dicts
with ``'poses'``); ``OUT.npz`` gets the same ``data`` plus ``data_cand``. Build it once per split
(candidates come from the same split).

The official repository ships ``data_cand`` inside its preprocessed files but not the code that made
it (``docs/official-code.md``, "data_cand"). We rebuild it the way the sampler consumes it: for a sequence ``s``
with last history pose ``x = s[t_his - 1]`` (history taken at the sequence start) and an action
``a``, the sequences ``c`` of ``a`` are ranked by the nearest-frame distance

    ``d(s, c) = min_{j < W(c)} || c_j - x ||_2``,   ``W(c) = max(len(c) * window_fraction, window_min)``

over ``c``'s opening frames (the same window the sampler searches), ``s`` itself excluded, and the
``top_k`` best are kept (all if ``top_k`` is None).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from wat.errors import DataError
from wat.files import atomic_write
from wat.readers import read_npz


def opening_window(length: int, window_fraction: float, window_min: int) -> int:
    """Number of opening frames searched for the nearest frame (official: ``max(T // 10, 25)``).

    Args:
        length: sequence length ``T``.
        window_fraction: fraction of the sequence (official 0.1).
        window_min: lower bound in frames (official 25; BABEL 10).

    Returns:
        The window length, at most ``length``.
    """
    return int(min(length, max(int(length * window_fraction), window_min)))


def _pack_openings(seqs: list[np.ndarray], window_fraction: float, window_min: int) -> tuple[np.ndarray, np.ndarray]:
    """Stack every sequence's opening window into ``(n, W_max, D)`` plus a validity mask ``(n, W_max)``."""
    wins = [opening_window(len(s), window_fraction, window_min) for s in seqs]
    w_max = max(wins)
    dim = seqs[0].shape[1]
    packed = np.zeros((len(seqs), w_max, dim), dtype=np.float64)
    valid = np.zeros((len(seqs), w_max), dtype=bool)
    for i, (s, w) in enumerate(zip(seqs, wins, strict=True)):
        packed[i, :w] = s[:w]
        valid[i, :w] = True
    return packed, valid


def nearest_frame_distances(queries: np.ndarray, seqs: list[np.ndarray], window_fraction: float,
                            window_min: int) -> np.ndarray:
    """Distance from each query pose to the nearest opening frame of each sequence.

    Args:
        queries: ``(Q, D)`` poses.
        seqs: ``n`` sequences ``(T_i, D)``.
        window_fraction: see :func:`opening_window`.
        window_min: see :func:`opening_window`.

    Returns:
        ``(Q, n)`` distances ``min_j ||seq_j - query||``.
    """
    packed, valid = _pack_openings(seqs, window_fraction, window_min)  # (n, W, D), (n, W)
    n, w, d = packed.shape
    flat = packed.reshape(n * w, d)
    # ||a-b||^2 = |a|^2 + |b|^2 - 2ab, one GEMM for all pairs.
    sq = (queries**2).sum(1)[:, None] + (flat**2).sum(1)[None, :] - 2.0 * queries @ flat.T  # (Q, n*W)
    dist = np.sqrt(np.maximum(sq, 0.0)).reshape(len(queries), n, w)
    dist = np.where(valid[None], dist, np.inf)
    return dist.min(axis=2)


def build_candidates(data: dict[str, list[np.ndarray]], t_his: int, window_fraction: float, window_min: int,
                     top_k: int | None) -> dict[str, dict[str, np.ndarray]]:
    """Build ``data_cand`` for sequences in the official layout.

    Args:
        data: action -> list of ``(T, D)`` sequences (the poses the search runs on).
        t_his: history length; the query pose of a sequence is its frame ``t_his - 1``.
        window_fraction: see :func:`opening_window`.
        window_min: see :func:`opening_window`.
        top_k: keep the best ``top_k`` candidates per (sequence, action); None keeps all.

    Returns:
        ``'<action>_<idx>'`` -> action' -> int64 indices into ``data[action']``, nearest first.
    """
    actions = list(data)
    out: dict[str, dict[str, np.ndarray]] = {}
    queries = {a: np.stack([np.asarray(s[t_his - 1], dtype=np.float64) for s in data[a]]) for a in actions}
    ranked: dict[tuple[str, str], np.ndarray] = {}
    for b in actions:
        seqs_b = [np.asarray(s, dtype=np.float64) for s in data[b]]
        for a in actions:
            dist = nearest_frame_distances(queries[a], seqs_b, window_fraction, window_min)  # (n_a, n_b)
            if a == b:
                np.fill_diagonal(dist, np.inf)  # a sequence is not its own candidate
            order = np.argsort(dist, axis=1, kind="stable")
            finite = np.take_along_axis(np.isfinite(dist), order, axis=1)
            ranked[(a, b)] = np.where(finite, order, -1)
    for a in actions:
        for i in range(len(data[a])):
            entry = {}
            for b in actions:
                row = ranked[(a, b)][i]
                row = row[row >= 0]
                entry[b] = (row if top_k is None else row[:top_k]).astype(np.int64)
            out[f"{a}_{i}"] = entry
    return out


def main(argv: list[str] | None = None) -> int:
    """CLI; returns the exit status."""
    p = argparse.ArgumentParser(prog="python -m wat.data.candidates", description=__doc__.splitlines()[0])
    p.add_argument("inp", type=Path, help="input .npz with 'data'")
    p.add_argument("out", type=Path, help="output .npz (data + data_cand)")
    p.add_argument("--t-his", type=int, required=True, help="history length (query pose = frame t_his - 1)")
    p.add_argument("--window-fraction", type=float, default=0.1, help="search window, fraction of a candidate")
    p.add_argument("--window-min", type=int, default=25, help="search window lower bound (official 25; BABEL 10)")
    p.add_argument("--top-k", type=int, default=None, help="keep the best k per (sequence, action); default all")
    a = p.parse_args(argv)
    try:
        data = read_npz(a.inp)["data"].item()  # object arrays through a restricted unpickler
    except (DataError, KeyError, ValueError) as exc:
        print(f"error: {a.inp}: cannot read 'data' ({exc})", file=sys.stderr)
        return 1
    poses = {k: [s["poses"] if isinstance(s, dict) else s for s in v] for k, v in data.items()}
    short = [(k, i) for k, v in poses.items() for i, s in enumerate(v) if len(s) < a.t_his]
    if short:
        print(f"error: {a.inp}: sequence data['{short[0][0]}'][{short[0][1]}] is shorter than --t-his", file=sys.stderr)
        return 1
    cand = build_candidates(poses, a.t_his, a.window_fraction, a.window_min, a.top_k)
    arrays = {"data": np.array(data, dtype=object), "data_cand": np.array(cand, dtype=object)}
    atomic_write(a.out, lambda f: np.savez(f, **arrays))
    print(f"wrote {a.out}: data_cand for {len(cand)} sequences")
    return 0


if __name__ == "__main__":
    sys.exit(main())
