"""Time exact batched DTW (``wat.metrics.dtw``) against fastdtw on the GRAB eval shape.

One official GRAB Div_w batch: 20 groups (5 histories × 4 labels) × 45 pairs (nk = 10 samples) =
900 pairs, sequences padded to 527 frames × 165 dims, lengths U[75, 526], float32, random-walk data
from a seeded numpy generator (docs/performance.md, "Official DTW diversity").  fastdtw (pure Python) runs on
a random subset of the pairs and its time is scaled to 900 pairs; its error is measured against the
exact DTW of the same pairs.  Prints one JSON object.

Usage: ``python benchmarks/dtw.py [--threads 2] [--subset 45] [--repeats 3] [--chunk 64]``
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from wat.metrics import diversity_dtw, dtw, dtw_fastdtw  # noqa: E402

GROUPS, NK, T_PAD, DIM, LEN_LO, LEN_HI = 20, 10, 527, 165, 75, 526


def make_batch(seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``(G, K, T, D)`` float32 random walks and ``(G, K)`` int64 lengths in ``[75, 526]``."""
    rng = np.random.default_rng(seed)
    steps = rng.normal(scale=0.02, size=(GROUPS, NK, T_PAD, DIM)).astype(np.float32)
    samples = np.cumsum(steps, axis=2, dtype=np.float32)
    lengths = rng.integers(LEN_LO, LEN_HI + 1, size=(GROUPS, NK))
    return torch.from_numpy(samples), torch.from_numpy(lengths)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--subset", type=int, default=45, help="pairs timed with fastdtw (scaled to all pairs)")
    ap.add_argument("--radius", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3, help="timed runs of the exact DTW (median reported)")
    ap.add_argument("--chunk", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    samples, lengths = make_batch(args.seed)
    iu, ju = torch.triu_indices(NK, NK, offset=1)
    gi = torch.arange(GROUPS).repeat_interleave(iu.numel())
    ii, jj = iu.repeat(GROUPS), ju.repeat(GROUPS)
    a, b = samples[gi, ii], samples[gi, jj]  # (900, 527, 165) each
    la, lb = lengths[gi, ii], lengths[gi, jj]
    n_pairs = int(gi.numel())

    dtw(a[:8], b[:8], la[:8], lb[:8])  # warm-up (allocator, thread pool)
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        cost, plen = dtw(a, b, la, lb, chunk=args.chunk)
        times.append(time.perf_counter() - t0)
    exact_s = float(np.median(times))

    t0 = time.perf_counter()
    div_w = diversity_dtw(samples, lengths, chunk=args.chunk)
    div_s = time.perf_counter() - t0
    div_ref = (cost / plen.to(cost.dtype)).view(GROUPS, -1).mean(dim=1)

    rng = np.random.default_rng(args.seed + 1)
    sub = torch.from_numpy(np.sort(rng.choice(n_pairs, size=min(args.subset, n_pairs), replace=False)))
    t0 = time.perf_counter()
    f_cost, f_len = dtw_fastdtw(a[sub], b[sub], la[sub], lb[sub], radius=args.radius)
    fast_sub_s = time.perf_counter() - t0
    fast_s = fast_sub_s * n_pairs / sub.numel()

    e_cost, e_len = cost[sub].double(), plen[sub].double()
    rel_cost = (f_cost.double() - e_cost).abs() / e_cost
    rel_cpl = (f_cost.double() / f_len.double() - e_cost / e_len).abs() / (e_cost / e_len)
    cells = float((la.double() * lb.double()).sum())

    out = {
        "benchmark": "dtw_grab_eval_batch",
        "torch": torch.__version__,
        "python": platform.python_version(),
        "threads": args.threads,
        "shape": {
            "groups": GROUPS,
            "pairs_per_group": int(iu.numel()),
            "pairs": n_pairs,
            "T_pad": T_PAD,
            "D": DIM,
        },
        "lengths": {"lo": LEN_LO, "hi": LEN_HI, "mean": float(lengths.double().mean())},
        "dtype": "float32",
        "cells": cells,
        "exact": {
            "seconds": exact_s,
            "seconds_min": min(times),
            "runs": [round(t, 4) for t in times],
            "pairs_per_s": n_pairs / exact_s,
            "ns_per_cell": exact_s / cells * 1e9,
            "chunk": args.chunk,
        },
        "diversity_dtw_exact": {
            "seconds": div_s,
            "max_abs_diff_vs_dtw": float((div_w - div_ref).abs().max()),
        },
        "fastdtw": {
            "radius": args.radius,
            "subset_pairs": int(sub.numel()),
            "subset_seconds": fast_sub_s,
            "seconds_scaled": fast_s,
            "pairs_per_s": sub.numel() / fast_sub_s,
        },
        "speed_ratio_fastdtw_over_exact": fast_s / exact_s,
        "fastdtw_rel_err_cost": {"max": float(rel_cost.max()), "mean": float(rel_cost.mean())},
        "fastdtw_rel_err_cost_per_len": {"max": float(rel_cpl.max()), "mean": float(rel_cpl.mean())},
        "fastdtw_path_len_mismatches": int((f_len != plen[sub]).sum()),
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
