"""``python -m wat.data.build_candidates IN.npz OUT.npz --t-his N``: add ``data_cand`` to your own sequences.

``IN.npz`` holds ``data`` in the official layout (action -> list of ``(T, D)`` arrays, or of dicts
with ``'poses'``); ``OUT.npz`` gets the same ``data`` plus ``data_cand`` ranked as described in
:mod:`wat.data.candidates`. Build it once per split (candidates come from the same split).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from wat.data.candidates import build_candidates


def main(argv: list[str] | None = None) -> int:
    """CLI; returns the exit status."""
    p = argparse.ArgumentParser(prog="python -m wat.data.build_candidates", description=__doc__.splitlines()[0])
    p.add_argument("inp", type=Path, help="input .npz with 'data'")
    p.add_argument("out", type=Path, help="output .npz (data + data_cand)")
    p.add_argument("--t-his", type=int, required=True, help="history length (query pose = frame t_his - 1)")
    p.add_argument("--window-fraction", type=float, default=0.1, help="search window, fraction of a candidate")
    p.add_argument("--window-min", type=int, default=25, help="search window lower bound (official 25; BABEL 10)")
    p.add_argument("--top-k", type=int, default=None, help="keep the best k per (sequence, action); default all")
    a = p.parse_args(argv)
    try:
        with np.load(a.inp, allow_pickle=True) as z:
            data = z["data"].item()
    except (OSError, KeyError, ValueError) as exc:
        print(f"error: {a.inp}: cannot read 'data' ({exc})", file=sys.stderr)
        return 1
    poses = {k: [s["poses"] if isinstance(s, dict) else s for s in v] for k, v in data.items()}
    short = [(k, i) for k, v in poses.items() for i, s in enumerate(v) if len(s) < a.t_his]
    if short:
        print(f"error: {a.inp}: sequence data['{short[0][0]}'][{short[0][1]}] is shorter than --t-his", file=sys.stderr)
        return 1
    cand = build_candidates(poses, a.t_his, a.window_fraction, a.window_min, a.top_k)
    tmp = a.out.with_suffix(".tmp.npz")
    np.savez(tmp, data=np.array(data, dtype=object), data_cand=np.array(cand, dtype=object))
    tmp.replace(a.out)
    print(f"wrote {a.out}: data_cand for {len(cand)} sequences")
    return 0


if __name__ == "__main__":
    sys.exit(main())
