"""``python -m reports.claims``: does each qualitative claim of the paper about Tables 2-6 hold on our runs?

The claims are declared in ``reports/claims.yaml`` (the paper's sentence, the metric, the two groups of
runs and the relation). Every comparison is made per training seed on the runs' final metrics (each a
mean over the evaluation seeds), on every dataset of the experiment that has runs of both groups:

* ``>`` / ``<``: ``a > factor * b + offset`` / ``a < factor * b + offset`` (``factor`` 1 and ``offset``
  0 unless given; "does not drop by more than 10" is ``>`` with ``offset: -10``);
* ``~``: ``|a - b| <= tol``.

Verdict: **holds** when every training seed satisfies the comparison, **does not hold** when none
does, **mixed** otherwise, **no runs** when a group is missing. The table also gives each side as
mean ± std over training seeds (``ddof=0``) and the mean over runs of the evaluation-seed std, so the
reader sees both spreads. Output: ``claims.md`` and ``claims.csv`` in ``--out``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from reports.runs import check_identity, load_runs, one_per_seed, only_seeds, parse_seeds, select_runs

log = logging.getLogger("reports")

SPEC = Path(__file__).with_name("claims.yaml")
RELATIONS = (">", "<", "~")


def load_claims(path: str | Path | None = None) -> list[dict[str, Any]]:
    """The claims of ``reports/claims.yaml``, checked for the fields :func:`check_claims` needs.

    Raises:
        ValueError: a claim without ``id``/``metric``/``a``/``b``, an unknown relation, or ``~`` without ``tol``.
    """
    claims = yaml.safe_load(Path(path or SPEC).read_text())["claims"]
    for c in claims:
        missing = [k for k in ("id", "source", "metric", "relation", "a", "b") if k not in c]
        if missing:
            raise ValueError(f"claims.yaml: claim {c.get('id', '?')!r} lacks {missing}")
        if c["relation"] not in RELATIONS:
            raise ValueError(f"claims.yaml: claim {c['id']!r}: relation must be one of {list(RELATIONS)}")
        if c["relation"] == "~" and "tol" not in c:
            raise ValueError(f"claims.yaml: claim {c['id']!r}: relation '~' needs tol")
    return claims


def satisfied(a: float, b: float, relation: str, factor: float = 1.0, tol: float = 0.0, offset: float = 0.0) -> bool:
    """Whether ``a relation b`` holds: ``a > factor*b + offset``, ``a < factor*b + offset`` or ``|a - b| <= tol``."""
    if relation == ">":
        return a > factor * b + offset
    if relation == "<":
        return a < factor * b + offset
    if relation == "~":
        return abs(a - b) <= tol
    raise ValueError(f"unknown relation {relation!r}")


def per_seed(runs: pd.DataFrame, sel: Mapping[str, str], metric: str) -> pd.Series:
    """``metric`` of the runs matching ``sel``, indexed by training seed (NaN-free)."""
    g = select_runs(runs, sel)
    col = f"metrics.{metric}"
    if g.empty or col not in g:
        return pd.Series(dtype=float)
    return g.set_index(g["tags.seed"].astype(str))[col].dropna().astype(float)


def _spread(runs: pd.DataFrame, sel: Mapping[str, str], metric: str) -> float:
    """Mean over the selected runs of the evaluation-seed std of ``metric`` (NaN if not logged)."""
    g = select_runs(runs, sel)
    col = f"metrics.{metric}_std"
    return float(g[col].mean()) if not g.empty and col in g else float("nan")


def _fmt(s: pd.Series) -> str:
    return "—" if s.empty else f"{s.mean():.3g} ± {s.std(ddof=0):.2g}"


def check_claims(runs: pd.DataFrame, claims: Sequence[Mapping[str, Any]]) -> pd.DataFrame:
    """One row per (claim, comparison, dataset): both sides, the per-seed outcomes and the verdict."""
    rows = []
    datasets = sorted(runs["tags.dataset"].dropna().astype(str).unique()) if not runs.empty else []
    for c in claims:
        rel, factor, tol = c["relation"], float(c.get("factor", 1.0)), float(c.get("tol", 0.0))
        offset = float(c.get("offset", 0.0))
        metric_a, metric_b = c["metric"], c.get("metric_b", c["metric"])
        for b_sel in c["b"]:
            for ds in datasets:
                a = per_seed(runs, {"dataset": ds, **c["a"]}, metric_a)
                b = per_seed(runs, {"dataset": ds, **b_sel}, metric_b)
                seeds = sorted(set(a.index) & set(b.index))
                if a.empty and b.empty:
                    continue
                ok = [satisfied(a[s], b[s], rel, factor, tol, offset) for s in seeds]
                verdict = ("no runs" if not seeds else "holds" if all(ok) else
                           "does not hold" if not any(ok) else "mixed")
                rel_txt = {">": ">", "<": "<", "~": "≈"}[rel] + (f" {factor:g} ×" if factor != 1.0 else "") + (
                    f" (±{tol:g})" if rel == "~" else "")
                b_txt = f" {offset:+g}" if offset else ""
                rows.append({
                    "claim": c["id"], "source": c["source"], "dataset": ds,
                    "a": _label(c["a"], metric_a), "relation": rel_txt, "b": _label(b_sel, metric_b) + b_txt,
                    "a value": _fmt(a[seeds] if seeds else a), "b value": _fmt(b[seeds] if seeds else b),
                    "a eval std": _spread(runs, {"dataset": ds, **c["a"]}, metric_a),
                    "b eval std": _spread(runs, {"dataset": ds, **b_sel}, metric_b),
                    "seeds": len(seeds), "seeds satisfied": int(sum(ok)), "verdict": verdict,
                    "difference": float(np.mean([a[s] - b[s] for s in seeds])) if seeds else float("nan"),
                })
    return pd.DataFrame(rows)


def _label(sel: Mapping[str, str], metric: str) -> str:
    parts = [str(sel[k]) for k in ("method", "backbone", "ablation") if k in sel]
    return f"{metric} of {'/'.join(parts)}"


def to_markdown(table: pd.DataFrame) -> str:
    """The claims table as Markdown (one row per comparison)."""
    lines = ["| Claim (paper) | Dataset | Comparison | a: mean ± std over training seeds | b | seeds satisfied | "
             "Verdict |", "|---|---|---|---|---|---|---|"]
    for _, r in table.iterrows():
        lines.append(f"| {r['source']} | {r['dataset']} | {r['a']} {r['relation']} {r['b']} | {r['a value']} "
                     f"(eval std {r['a eval std']:.2g}) | {r['b value']} (eval std {r['b eval std']:.2g}) | "
                     f"{r['seeds satisfied']}/{r['seeds']} | **{r['verdict']}** |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (see the module docstring); returns the exit status."""
    p = argparse.ArgumentParser(prog="python -m reports.claims", description=__doc__.split("\n")[0])
    p.add_argument("--tracking-uri", default=None, help="MLflow store (default: the one python -m wat.run logs to)")
    p.add_argument("--experiment", default="reproduce-converged", help="MLflow experiment of the runs")
    p.add_argument("--out", default="reports_out", help="output folder (claims.md, claims.csv)")
    p.add_argument("--seeds", default=None, help="comma-separated training seeds to use (default: all)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    from reports.build import default_tracking

    uri = args.tracking_uri or default_tracking()[0]
    try:
        runs, _ = one_per_seed(only_seeds(load_runs(uri, args.experiment), parse_seeds(args.seeds)))
        check_identity(runs, allow_mixed=False)
    except (LookupError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return write_claims(runs, Path(args.out), f"{uri}: experiment {args.experiment!r}")


def write_claims(runs: pd.DataFrame, out: Path, where: str) -> int:
    """Check every claim on ``runs`` (``load_runs`` rows, one per seed) and write ``claims.csv`` and
    ``claims.md`` into ``out``; returns the exit status (1, one line on stderr and nothing written when
    the claims are malformed or no run belongs to any claim's groups; ``where`` names the runs' source)."""
    try:
        table = check_claims(runs, load_claims())
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if table.empty:
        print(f"error: {where} has no finished run of any claim's groups", file=sys.stderr)
        return 1
    out.mkdir(parents=True, exist_ok=True)
    table.to_csv(out / "claims.csv", index=False)
    (out / "claims.md").write_text(to_markdown(table))
    for verdict, n in table["verdict"].value_counts().items():
        log.info("%d comparisons: %s", n, verdict)
    log.info("claims: %s", out / "claims.md")
    return 0

if __name__ == "__main__":
    sys.exit(main())
