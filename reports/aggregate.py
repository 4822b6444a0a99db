"""The one statistics helper of every table: mean ± std of a metric over the seeds of a group of runs.

A group is the runs of one (dataset, method, backbone, ablation), one run per training seed; every
run logs a metric ``m`` as the mean over its evaluation seeds and each seed's value as
``m_seed<s>``. ``over`` chooses the population the ± describes:

* ``eval``: the evaluation seeds. Per evaluation seed, the value averaged over the training runs;
  mean ± std of those (with one training run: exactly the paper's/official "±").
* ``train``: the training seeds: mean ± std of each run's (evaluation-averaged) value.
* ``both``: every (training run, evaluation seed) value pooled.

Metrics without per-seed values (e.g. ``params``) use the runs' values in every mode. The std is
``np.std`` with ``ddof`` (0 by default, the official convention; see ``wat.metrics.stats``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import pandas as pd

from wat.metrics.stats import mean_std

OVER = ("eval", "train", "both")


@dataclass(frozen=True)
class Stat:
    """An aggregated cell: ``mean``, ``std`` and ``n`` (how many values entered)."""

    mean: float
    std: float
    n: int


def seed_columns(runs: pd.DataFrame, metric: str) -> list[str]:
    """Columns ``metrics.<metric>_seed<s>`` present in ``runs``, in seed order."""
    pat = re.compile(rf"^metrics\.{re.escape(metric)}_seed(-?\d+)$")
    cols = [(int(m.group(1)), c) for c in runs.columns if (m := pat.match(c))]
    return [c for _, c in sorted(cols)]


def aggregate(runs: pd.DataFrame, metric: str, over: str = "eval", ddof: int = 0) -> Stat | None:
    """Mean ± std of ``metric`` over one group's runs (see the module docstring).

    Args:
        runs: the group's runs (``load_runs`` rows), one per training seed.
        metric: metric name without the ``metrics.`` prefix.
        over: ``eval`` | ``train`` | ``both``.
        ddof: delta degrees of freedom of the std.

    Returns:
        The statistic, or None if no run has the metric.

    Raises:
        ValueError: for an unknown ``over``.
    """
    if over not in OVER:
        raise ValueError(f"over must be one of {OVER}, got {over!r}")
    col = f"metrics.{metric}"
    if runs.empty or col not in runs or runs[col].isna().all():
        return None
    per_run = runs[col].dropna().to_numpy(dtype=np.float64)
    seeds = seed_columns(runs, metric)
    if over == "train" or not seeds:
        values = per_run
    else:
        table = runs.loc[runs[col].notna(), seeds].to_numpy(dtype=np.float64)  # (runs, eval seeds)
        if np.isnan(table).any():
            raise ValueError(f"{metric}: the runs of this group were evaluated on different seeds "
                             f"({', '.join(s.split('_seed')[-1] for s in seeds)}); aggregate with over=train")
        values = table.mean(axis=0) if over == "eval" else table.reshape(-1)
    if values.size <= ddof:
        mean, std = float(values.mean()), float("nan")
    else:
        mean, std = mean_std(values, ddof=ddof)
    return Stat(mean, std, int(values.size))


def describe_over(over: str, n_train: tuple[int, int], n_eval: tuple[int, int]) -> str:
    """Caption sentence naming what the ± is over, with the (min, max) counts of the table's cells."""

    def count(r: tuple[int, int], what: str) -> str:
        lo, hi = r
        return f"{lo} {what}" + ("" if hi == 1 else "s") if lo == hi else f"{lo}-{hi} {what}s"

    tr, ev = count(n_train, "training seed"), count(n_eval, "evaluation seed")
    if over == "eval":
        return f"Mean $\\pm$ std over {ev} (averaged over {tr})."
    if over == "train":
        return f"Mean $\\pm$ std over {tr} (each averaged over {ev})."
    return f"Mean $\\pm$ std over every (training seed, evaluation seed) pair ({tr} $\\times$ {ev})."
