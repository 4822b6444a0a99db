"""Where a table cell's spread comes from: training seeds, evaluation seeds and the evaluator.

``python -m reports.build --variance-split`` writes ``variance_split.md`` / ``.csv`` for every table it builds.

A cell of a table is one group of runs (one per training seed ``t``) and one metric. Every run logs the metric
for each evaluation seed ``s`` (``<m>_seed<s>``) and, scored by an evaluator of more than one member, each
member's own value (``<m>_clf<c>_seed<s>``, :func:`wat.evaluate.distribution_scores`): the samples of every
(run, evaluation seed) are read by every classifier seed ``c`` at evaluation time, so nothing has to be
regenerated or stored to rescore them (the cost: each member's forward pass, docs/evaluation.md). That gives
``y[t, s, c]`` (:func:`cell_values`), a balanced design with evaluation seeds nested in training seeds and the
classifier seeds crossed with both (the same members score every run). :func:`components` splits its variance
with the method-of-moments (ANOVA) estimates of the random-effects model

    y[t, s, c] = mu + a[t] + b[t, s] + g[c] + e[t, s, c]

(``a`` training seed, ``b`` evaluation seed within it, ``g`` classifier seed, ``e`` the rest: how much the
classifiers disagree on one set of samples). A metric the classifier does not read (Div, Div_w, ADE, lengths)
has ``C = 1`` and no evaluator term. The components are variances of *one* draw (one trained model, one
evaluation seed, one classifier); a table cell averages ``T`` training and ``S`` evaluation seeds and is scored
by the ensemble, whose evaluator variance is about ``var_evaluator / C`` (exactly so for FID, the mean of the
members' FIDs).

Besides the components, plain spreads a reader can check by hand (ddof 1): ``sd_train``, the std over training
seeds of the cell's per-run value (what the table's ``--over train`` ± shows with ``--ddof 1``), and
``sd_evaluator``, the std over classifier seeds of each member's value averaged over the runs and evaluation
seeds (what one more classifier seed would move the cell by). The issue's target (docs/evaluation.md):
``sd_evaluator < sd_train`` for every Table-2 cell.

:func:`within_evaluator` lists the differences between two rows of a column that are no larger than the
evaluator's own spread of that difference: the std over classifier seeds of the per-member difference (the
same classifier scores both rows, so its main effect cancels and only the disagreement counts).
"""

from __future__ import annotations

import itertools
import re
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from reports.aggregate import seed_columns


@dataclass(frozen=True)
class Components:
    """The variance split of one cell (:func:`components`); variances of one draw, stds with ddof 1.

    Attributes:
        mean: mean of ``y`` over every training seed, evaluation seed and classifier seed.
        var_train, var_eval, var_evaluator, var_residual: the ANOVA estimates (negative estimates clipped to 0).
        sd_train: std over training seeds of the per-run value (NaN with one run).
        sd_evaluator: std over classifier seeds of the members' values averaged over runs and evaluation seeds
            (NaN with one member).
        n_train, n_eval, n_evaluator: the design's ``T``, ``S``, ``C``.
    """

    mean: float
    var_train: float
    var_eval: float
    var_evaluator: float
    var_residual: float
    sd_train: float
    sd_evaluator: float
    n_train: int
    n_eval: int
    n_evaluator: int


def _sd(x: np.ndarray) -> float:
    return float(np.std(x, ddof=1)) if x.size > 1 else float("nan")


def components(y: np.ndarray, per_run: np.ndarray | None = None) -> Components:
    """Split the variance of ``y`` ``(T, S, C)`` into training-seed, evaluation-seed, evaluator and residual parts.

    Balanced method-of-moments estimates (see the module docstring), with ``ybar`` means over the dotted axes:

    * ``MS_T = S C sum_t (ybar_t.. - ybar)^2 / (T - 1)``, ``MS_S = C sum_ts (ybar_ts. - ybar_t..)^2 / (T (S - 1))``,
      ``MS_C = T S sum_c (ybar_..c - ybar)^2 / (C - 1)``,
      ``MS_E = sum (y - ybar_ts. - ybar_..c + ybar)^2 / ((T S - 1)(C - 1))``;
    * ``var_train = (MS_T - MS_S) / (S C)``, ``var_eval = (MS_S - MS_E) / C``,
      ``var_evaluator = (MS_C - MS_E) / (T S)``,
      ``var_residual = MS_E``; with ``C = 1``: ``var_eval = MS_S``, no evaluator or residual term. A factor with one
      level has no estimate (0; with ``T = 1`` the training variance cannot be told apart and is reported NaN).

    Args:
        y: ``(T, S, C)`` values, no NaN.
        per_run: ``(T,)`` the table's value of each run (the ensemble's), for ``sd_train``; default ``y``'s run means.
    """
    y = np.asarray(y, dtype=np.float64)
    if y.ndim != 3 or 0 in y.shape or np.isnan(y).any():
        raise ValueError(f"y must be a (T, S, C) array without NaN, got shape {y.shape}")
    t, s, c = y.shape
    grand = y.mean()
    m_t = y.mean(axis=(1, 2))  # (T,)
    m_ts = y.mean(axis=2)  # (T, S)
    m_c = y.mean(axis=(0, 1))  # (C,)
    ms_t = s * c * ((m_t - grand) ** 2).sum() / (t - 1) if t > 1 else float("nan")
    ms_s = c * ((m_ts - m_t[:, None]) ** 2).sum() / (t * (s - 1)) if s > 1 else 0.0
    if c > 1:
        ms_c = t * s * ((m_c - grand) ** 2).sum() / (c - 1)
        resid = y - m_ts[:, :, None] - m_c[None, None, :] + grand
        ms_e = (resid**2).sum() / ((t * s - 1) * (c - 1)) if t * s > 1 else 0.0
        var_c, var_e = max(0.0, (ms_c - ms_e) / (t * s)), ms_e
    else:
        ms_e, var_c, var_e = 0.0, 0.0, 0.0
    var_s = max(0.0, (ms_s - ms_e) / c)
    var_t = max(0.0, (ms_t - ms_s) / (s * c)) if t > 1 else float("nan")
    runs = m_t if per_run is None else np.asarray(per_run, dtype=np.float64)
    return Components(float(grand), float(var_t), float(var_s), float(var_c), float(var_e), _sd(runs), _sd(m_c),
                      t, s, c)


def member_seeds(group: pd.DataFrame, metric: str) -> list[int]:
    """The classifier seeds ``c`` of the columns ``metrics.<metric>_clf<c>_seed<s>`` of ``group``, sorted."""
    pat = re.compile(rf"^metrics\.{re.escape(metric)}_clf(-?\d+)_seed(-?\d+)$")
    return sorted({int(m.group(1)) for col in group.columns if (m := pat.match(col))})


def cell_values(group: pd.DataFrame, metric: str) -> np.ndarray | None:
    """``y[t, s, c]`` of one cell: runs (training seeds) x evaluation seeds x classifier seeds.

    Per-member columns ``<metric>_clf<c>_seed<s>`` where the runs have them, else the metric's own per-seed
    columns as ``C = 1``. None when the runs have no per-seed values (or not on the same seeds).
    """
    col = f"metrics.{metric}"
    if group.empty or col not in group or group[col].isna().all():
        return None
    group = group[group[col].notna()]
    seeds = [int(c.rsplit("_seed", 1)[1]) for c in seed_columns(group, metric)]
    if not seeds:
        return None
    members = member_seeds(group, metric)
    names = ([[f"metrics.{metric}_clf{c}_seed{s}" for c in members] for s in seeds] if members
             else [[f"metrics.{metric}_seed{s}"] for s in seeds])
    if any(n not in group for row in names for n in row):
        return None
    y = np.stack([group[row].to_numpy(dtype=np.float64) for row in names], axis=1)  # (T, S, C)
    return None if np.isnan(y).any() else y


def within_evaluator(labels: list[str], values: list[np.ndarray | None]) -> list[tuple[str, str, float, float]]:
    """The pairs of rows whose difference is no larger than the evaluator's spread of it.

    Args:
        labels: one label per row.
        values: per row its ``y[t, s, c]`` (None: no value), all with the same ``C > 1`` to compare.

    Returns:
        ``(row a, row b, mean difference a - b, std over classifier seeds of the per-member difference)`` for each
        pair with ``|difference| <= std`` (ddof 1).
    """
    out = []
    for (la, ya), (lb, yb) in itertools.combinations(zip(labels, values, strict=True), 2):
        if ya is None or yb is None or ya.shape[2] < 2 or ya.shape[2] != yb.shape[2]:
            continue
        d = ya.mean(axis=(0, 1)) - yb.mean(axis=(0, 1))  # (C,) the difference as each classifier seed sees it
        sd = float(np.std(d, ddof=1))
        if abs(float(d.mean())) <= sd:
            out.append((la, lb, float(d.mean()), sd))
    return out


def split_table(t: object, runs: pd.DataFrame) -> tuple[pd.DataFrame, list[str]]:
    """Every cell of a built :class:`reports.tables.Table` split by source, and its within-evaluator differences.

    Returns:
        ``(frame, lines)``: one row per cell with a value (``table``, ``row``, ``column``, ``metric`` and the
        :class:`Components` fields, plus ``evaluator_below_train``), and Markdown bullet lines naming the
        differences of :func:`within_evaluator` per column (reference rows left out).
    """
    from reports.runs import select_runs

    rows, lines = [], []
    for j, col in enumerate(t.cols):
        col_label = " ".join(e.md for e in col)
        labels, ys = [], []
        for i, row in enumerate(t.rows):
            metric = t.metric[i][j] if t.metric else None
            if metric is None:
                continue
            group = select_runs(runs, t.select[i][j])
            y = cell_values(group, metric)
            if y is None:
                continue
            per_run = group[f"metrics.{metric}"].dropna().to_numpy(dtype=np.float64)
            comp = components(y, per_run)
            label = " / ".join(e.md for e in row)
            rows.append({"table": t.name, "row": label, "column": col_label, "metric": metric, **asdict(comp),
                         "evaluator_below_train": bool(comp.sd_evaluator < comp.sd_train)
                         if comp.n_evaluator > 1 and comp.n_train > 1 else None})
            if not t.reference[i]:
                labels.append(label)
                ys.append(y)
        for a, b, d, sd in within_evaluator(labels, ys):
            lines.append(f"- {t.name}, {col_label}: {a} − {b} = {d:+.3g}, within the evaluator's spread of it "
                         f"(std over classifier seeds {sd:.3g})")
    return pd.DataFrame(rows), lines


def to_markdown(frame: pd.DataFrame, lines: list[str]) -> str:
    """The variance split as Markdown: one table per built table, then the within-evaluator differences."""
    out = ["# Variance split by source", "",
           "Std of one draw (training seed / evaluation seed / classifier seed / residual: √ of the ANOVA components, "
           "reports/variance.py), and the plain stds over training seeds and over classifier seeds (ddof 1).", ""]
    for name, part in frame.groupby("table", sort=False):
        out += [f"## {name}", "", "| row | column | mean | sd train | sd eval | sd evaluator | sd residual | "
                "std over training seeds | std over classifier seeds | evaluator < training |",
                "|---|---|---|---|---|---|---|---|---|---|"]
        for _, r in part.iterrows():
            flag = {True: "yes", False: "**no**", None: "n/a"}[r["evaluator_below_train"]]
            out.append(f"| {r['row']} | {r['column']} | {r['mean']:.3g} | {np.sqrt(r['var_train']):.3g} | "
                       f"{np.sqrt(r['var_eval']):.3g} | {np.sqrt(r['var_evaluator']):.3g} | "
                       f"{np.sqrt(r['var_residual']):.3g} | {r['sd_train']:.3g} | {r['sd_evaluator']:.3g} | {flag} |")
        out.append("")
    out += ["## Differences within the evaluator's own spread", ""] + (lines or ["none"]) + [""]
    return "\n".join(out)
