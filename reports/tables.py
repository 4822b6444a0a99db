"""Tables from declarative specs (``reports/tables.yaml``): cells, best values, missing runs.

``build_table`` turns one spec and the runs into a :class:`Table` (numbers, not text); ``render``
writes it as LaTeX, Markdown and CSV. Nothing here knows a particular table: rows and columns are
products of axes, every axis entry adds a run selector and/or the cell's metric (module docstring of
the YAML file).
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from reports.aggregate import Stat, aggregate, seed_columns
from reports.runs import GROUP, select_runs
from wat.metrics.stats import format_mean_std

log = logging.getLogger("reports")

SPECS = Path(__file__).with_name("tables.yaml")
"""The default table specs."""


class SpecError(ValueError):
    """A table spec that cannot be built (unknown axis, conflicting selectors, ...)."""


@dataclass(frozen=True)
class Entry:
    """One value of an axis: labels, run selector, metric template and how to print/compare it."""

    key: str
    latex: str
    md: str
    select: Mapping[str, str] = field(default_factory=dict)
    metric: str | None = None
    vars: Mapping[str, Any] = field(default_factory=dict)
    better: str | None = None
    decimals: int | None = None
    value: str | None = None


@dataclass
class Table:
    """A built table: ``rows``/``cols`` are tuples of entries (one per axis); ``cells[i][j]`` the stats.

    ``text_md[i][j]`` / ``text_latex[i][j]`` hold the printed cells, ``best[i][j]`` whether the cell is
    bold, ``missing`` the selectors of groups with no finished run, ``n_train``/``n_eval`` the
    (min, max) number of training runs / evaluation values behind the cells.
    """

    name: str
    spec: Mapping[str, Any]
    row_axes: list[str]
    col_axes: list[str]
    rows: list[tuple[Entry, ...]]
    cols: list[tuple[Entry, ...]]
    cells: list[list[Stat | None]]
    text_md: list[list[str]]
    text_latex: list[list[str]]
    best: list[list[bool]]
    missing: list[dict[str, str]]
    n_train: tuple[int, int] = (0, 0)
    n_eval: tuple[int, int] = (0, 0)
    select: list[list[dict[str, str]]] = field(default_factory=list)
    metric: list[list[str | None]] = field(default_factory=list)


def load_specs(path: str | Path | None = None) -> dict[str, Any]:
    """The parsed spec file (default: ``reports/tables.yaml``)."""
    p = Path(path) if path is not None else SPECS
    try:
        specs = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise SpecError(f"{p}: cannot read the table specs ({exc})") from exc
    if not isinstance(specs, dict) or "tables" not in specs:
        raise SpecError(f"{p}: expected a mapping with a 'tables' entry")
    return specs


def _entry(key: str, raw: Mapping[str, Any]) -> Entry:
    return Entry(key=key, latex=str(raw.get("latex", key)), md=str(raw.get("md", raw.get("latex", key))),
                 select={k: str(v) for k, v in (raw.get("select") or {}).items()}, metric=raw.get("metric"),
                 vars=dict(raw.get("vars") or {}), better=raw.get("better"), decimals=raw.get("decimals"),
                 value=raw.get("value"))


def dataset_entry(specs: Mapping[str, Any], name: str) -> Entry:
    """The ``dataset`` axis entry of ``name`` (its display labels from the specs, else the escaped name)."""
    raw = (specs.get("datasets") or {}).get(name) or {"latex": name.replace("_", r"\_"), "md": name}
    return _entry(name, {**raw, "select": {"dataset": name}})


def axis_entries(specs: Mapping[str, Any], table: Mapping[str, Any], axis: str, datasets: Sequence[str]
                 ) -> list[Entry]:
    """Entries of ``axis`` for ``table``: the datasets, or the named list restricted by ``table[axis]``."""
    if axis == "dataset":
        return [dataset_entry(specs, d) for d in datasets]
    pool = specs.get(axis)
    if not isinstance(pool, Mapping):
        raise SpecError(f"axis {axis!r} is not defined in the specs (known: dataset, "
                        f"{', '.join(k for k, v in specs.items() if isinstance(v, Mapping) and k != 'tables')})")
    keys = table.get(axis) or list(pool)
    unknown = [k for k in keys if k not in pool]
    if unknown:
        raise SpecError(f"axis {axis!r}: unknown entries {unknown} (known: {list(pool)})")
    entries = [_entry(k, pool[k]) for k in keys]
    if axis == "metrics":  # the metric of a `metrics` entry is its own key
        entries = [Entry(**{**e.__dict__, "metric": e.metric or e.key}) for e in entries]
    return entries


def _merge(filt: Mapping[str, str], entries: Sequence[Entry], where: str) -> tuple[dict[str, str], Entry | None]:
    """The cell's selector (filter and every entry's) and the entry that carries its metric/value."""
    sel = {k: str(v) for k, v in filt.items()}
    carrier = None
    for e in entries:
        for k, v in e.select.items():
            if k in sel and sel[k] != v:
                raise SpecError(f"{where}: selectors disagree on {k} ({sel[k]!r} vs {v!r})")
            sel[k] = v
        if e.metric is not None or e.value is not None:
            if carrier is not None:
                raise SpecError(f"{where}: two axes set the metric ({carrier.key}, {e.key})")
            carrier = e
    return sel, carrier


def _fmt(stat: Stat | None, decimals: int, latex: bool) -> str:
    """A cell: ``wat.metrics.stats.format_mean_std`` (Markdown: with a plain ``±``); a dash when missing."""
    if stat is None:
        return "---" if latex else "—"
    if stat.std != stat.std:  # too few values for the std at this ddof
        text = f"{stat.mean:.{decimals}f} $\\pm$ n/a"
    else:
        text = format_mean_std(stat.mean, stat.std, decimals)
    return text if latex else text.replace(r" $\pm$ ", " ± ")


def build_table(name: str, specs: Mapping[str, Any], runs: pd.DataFrame, datasets: Sequence[str],
                over: str = "eval", ddof: int = 0) -> Table:
    """Build table ``name`` of ``specs`` from ``runs`` (``load_runs`` rows, one per seed) on ``datasets``.

    Raises:
        SpecError: for a spec that does not describe a table, or a cell whose selector picks runs
            of more than one (dataset, method, backbone, ablation) group.
    """
    if name not in specs["tables"]:
        raise SpecError(f"unknown table {name!r}; the specs define {list(specs['tables'])}")
    t = specs["tables"][name]
    row_axes, col_axes = list(t["rows"]), list(t["columns"])
    rows = list(itertools.product(*[axis_entries(specs, t, a, datasets) for a in row_axes]))
    cols = list(itertools.product(*[axis_entries(specs, t, a, datasets) for a in col_axes]))
    kind = t.get("kind", "stats")
    filt = t.get("filter") or {}
    out = Table(name, t, row_axes, col_axes, rows, cols, [], [], [], [], [])
    missing: dict[tuple[tuple[str, str], ...], dict[str, str]] = {}
    n_tr: list[int] = []
    n_ev: list[int] = []
    for r in rows:
        crow, mrow, lrow, srow, metrow = [], [], [], [], []
        for c in cols:
            where = f"{name} cell ({', '.join(e.key for e in (*r, *c))})"
            sel, carrier = _merge(filt, (*r, *c), where)
            if carrier is None:
                raise SpecError(f"{where}: no axis sets a metric")
            group = select_runs(runs, sel)
            srow.append(sel)
            if kind == "values":
                text = _value_cell(group, carrier, where)
                crow.append(None)
                mrow.append(text)
                lrow.append(text if text != "—" else "---")
                metrow.append(None)
                continue
            keys = group[[f"tags.{k}" for k in GROUP]].drop_duplicates() if not group.empty else group
            if len(keys) > 1:
                raise SpecError(f"{where}: the selector {sel} matches {len(keys)} groups of runs; select "
                                f"{', '.join(k for k in GROUP if k not in sel)} in the spec")
            metric = carrier.metric.format(**{k: v for e in (*r, *c) for k, v in e.vars.items()})
            stat = aggregate(group, metric, over, ddof) if not group.empty else None
            if group.empty:
                missing[tuple(sorted(sel.items()))] = sel
            else:
                n_tr.append(len(group))
                if stat is not None:
                    n_ev.append(len(seed_columns(group, metric)))
            dec = 2 if carrier.decimals is None else int(carrier.decimals)
            crow.append(stat)
            mrow.append(_fmt(stat, dec, latex=False))
            lrow.append(_fmt(stat, dec, latex=True))
            metrow.append(metric)
        out.cells.append(crow)
        out.text_md.append(mrow)
        out.text_latex.append(lrow)
        out.select.append(srow)
        out.metric.append(metrow)
    out.missing = list(missing.values())
    out.n_train = (min(n_tr), max(n_tr)) if n_tr else (0, 0)
    out.n_eval = (min(n_ev), max(n_ev)) if n_ev else (0, 0)
    out.best = _best(out, t.get("best_within", None) if kind != "values" else None)
    return out


def table_groups(tables: Sequence[Table]) -> list[dict[str, str]]:
    """The distinct (dataset, method, backbone, ablation) selectors of the tables' statistics cells, in order."""
    groups: list[dict[str, str]] = []
    for t in tables:
        if t.spec.get("kind", "stats") == "values":
            continue
        for row in t.select:
            for sel in row:
                g = {k: sel[k] for k in GROUP if k in sel}
                if g not in groups:
                    groups.append(g)
    return groups


def _value_cell(group: pd.DataFrame, carrier: Entry, where: str) -> str:
    """A ``kind: values`` cell: ``carrier.value`` formatted with the newest run's metrics ('—' if absent)."""
    if group.empty:
        return "—"
    texts = []
    for _, run in group.sort_values("start_time", ascending=False).iterrows():
        vals = {k[len("metrics."):]: v for k, v in run.items() if k.startswith("metrics.") and v == v}
        try:
            texts.append(carrier.value.format(**vals))
        except KeyError:
            continue  # a run from before these statistics were logged
    if not texts:
        return "—"
    if len(set(texts)) > 1:
        log.warning("%s: runs disagree (%s); showing the newest", where, sorted(set(texts)))
    return texts[0]


def _best(t: Table, within: Sequence[str] | None) -> list[list[bool]]:
    """Bold mask: per column, the best mean among rows sharing the ``within`` axes (ties at print precision)."""
    best = [[False] * len(t.cols) for _ in t.rows]
    if within is None:
        return best
    unknown = [a for a in within if a not in t.row_axes]
    if unknown:
        raise SpecError(f"{t.name}: best_within names {unknown}, not row axes {t.row_axes}")
    pos = [t.row_axes.index(a) for a in within]
    for j, col in enumerate(t.cols):
        blocks: dict[tuple[str, ...], list[int]] = {}
        carriers: dict[tuple[str, ...], Entry] = {}
        for i, r in enumerate(t.rows):
            carrier = next(e for e in (*r, *col) if e.metric is not None)  # rows of one block share it
            key = (*(r[p].key for p in pos), carrier.key)
            blocks.setdefault(key, []).append(i)
            carriers[key] = carrier
        for key, idx in blocks.items():
            carrier = carriers[key]
            if carrier.better not in ("higher", "lower"):
                continue
            dec = 2 if carrier.decimals is None else int(carrier.decimals)
            vals = {i: round(t.cells[i][j].mean, dec) for i in idx if t.cells[i][j] is not None}
            if len(vals) < 2:
                continue
            target = max(vals.values()) if carrier.better == "higher" else min(vals.values())
            for i, v in vals.items():
                best[i][j] = v == target
    return best
