"""The exact ``python -m wat.run`` commands that would produce the runs a table lacks.

A missing cell's selector names its (dataset, method, backbone, ablation); the rest of the command
comes from the runs that do exist: the Hydra overrides they were launched with (tag ``overrides``,
the most common one, identity keys removed) and the training seeds they cover. A group with only
some of those seeds gets a command for the others. DLow needs no extra command: ``method=dlow``
finds or trains its first stage itself (``method.model.stage1_run_id: auto``).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence

import pandas as pd

from reports.runs import GROUP, select_runs
from reports.tables import Table, table_groups

IDENTITY = (*GROUP, "seed", "method.model.stage1_run_id")
"""Override keys that a missing run's own selector sets (removed from the borrowed overrides)."""


def base_overrides(runs: pd.DataFrame) -> list[str]:
    """The most common ``overrides`` tag of ``runs`` without the identity keys."""
    if runs.empty or "tags.overrides" not in runs:
        return []
    common = Counter(runs["tags.overrides"].fillna("")).most_common(1)[0][0]
    return [o for o in common.split() if o.split("=", 1)[0].lstrip("+~") not in IDENTITY]


def _seeds(runs: pd.DataFrame) -> list[str]:
    if runs.empty:
        return ["0"]
    return sorted({str(s) for s in runs["tags.seed"].dropna()}, key=lambda s: (len(s), s))


def _command(sel: Mapping[str, str], seeds: Sequence[str], base: Sequence[str]) -> str:
    parts = ["python -m wat.run"] + (["-m"] if len(seeds) > 1 else [])
    parts += [f"{k}={sel[k]}" for k in GROUP if k in sel] + list(base)
    parts.append(f"seed={','.join(seeds)}")
    return " ".join(parts)


def commands_for(sel: Mapping[str, str], seeds: Sequence[str], base: Sequence[str]) -> list[str]:
    """Commands producing the runs of ``sel`` for ``seeds`` (one ``-m`` command for several seeds)."""
    return [_command(sel, seeds, base)]


def missing_commands(tables: Sequence[Table], runs: pd.DataFrame) -> list[str]:
    """One line per missing run group of ``tables`` (absent, or lacking some training seeds)."""
    base, seeds = base_overrides(runs), _seeds(runs)
    out: list[str] = []
    for sel in table_groups(tables):
        have = {str(s) for s in select_runs(runs, sel)["tags.seed"]} if not runs.empty else set()
        lack = [s for s in seeds if s not in have]
        if lack:
            out += commands_for(sel, lack, base)
    return out
