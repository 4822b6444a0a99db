"""Tables from declarative specs (``reports/tables.yaml``): cells, best values, missing runs, reference rows.

``build_table`` turns one spec and the runs into a :class:`Table` (numbers, not text); ``render``
writes it as LaTeX, Markdown and CSV. Nothing here knows a particular table: rows and columns are
products of axes, every axis entry adds a run selector and/or the cell's metric (module docstring of
the YAML file). A table's ``references`` (the reference predictors of ``baselines/reference.py``) add rows
below each block of its outermost row axis: their own selector instead of the table's filter, never bold,
and checked against the methods by :func:`reference_flags`.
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
    role: str | None = None
    metric_as: Mapping[str, str] = field(default_factory=dict)
    undefined_with: str | None = None


@dataclass
class Table:
    """A built table: ``rows``/``cols`` are tuples of entries (one per axis); ``cells[i][j]`` the stats.

    ``text_md[i][j]`` / ``text_latex[i][j]`` hold the printed cells, ``best[i][j]`` whether the cell is
    bold, ``missing`` the selectors of groups with no finished run, ``n_train``/``n_eval`` the
    (min, max) number of training runs / evaluation values behind the cells. ``reference[i]`` says whether
    row ``i`` is a reference predictor's (never bold), ``flags`` the lines :func:`reference_flags` raised on
    them, ``note`` what the caption says about them.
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
    reference: list[bool] = field(default_factory=list)
    flags: list[str] = field(default_factory=list)
    note: str = ""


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
                 value=raw.get("value"), role=raw.get("role"), metric_as=dict(raw.get("metric_as") or {}),
                 undefined_with=raw.get("undefined_with"))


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


REFERENCE_FILLER = Entry(key="ref", latex="ref.", md="ref.")
"""The label of a reference row on the row axes between the outermost one and the last (Table 5: the backbone)."""


def with_references(rows: list[tuple[Entry, ...]], refs: Sequence[Entry]) -> tuple[list[tuple[Entry, ...]], list[bool]]:
    """``rows`` with the reference rows after each block of the outermost row axis (after all rows for a
    one-axis table), and the mask of the reference rows.

    A reference row is ``(outer entry, ref. ..., reference entry)``: it keeps the block's outermost entry (its
    dataset), :data:`REFERENCE_FILLER` on the middle axes and the reference on the last one.
    """
    if not refs or not rows:  # no dataset to show: no reference row either
        return rows, [False] * len(rows)
    if len(rows[0]) == 1:
        return [*rows, *((e,) for e in refs)], [False] * len(rows) + [True] * len(refs)
    out: list[tuple[Entry, ...]] = []
    mask: list[bool] = []
    for _, block in itertools.groupby(rows, key=lambda r: r[0].key):
        block = list(block)
        outer, middle = block[0][0], (REFERENCE_FILLER,) * (len(block[0]) - 2)
        out += [*block, *((outer, *middle, e) for e in refs)]
        mask += [False] * len(block) + [True] * len(refs)
    return out, mask


def reference_flags(where: str, methods: Mapping[str, Mapping[str, float]], oracle: Mapping[str, float] | None,
                    label_blind: Mapping[str, float] | None, chance: float | None, decimals: Mapping[str, int]
                    ) -> list[str]:
    """What the reference rows say is wrong with a block of a table (one line each; none when all is well).

    A method's own-label Acc (``acc_own``) above the GT oracle's, or its ``fid_tr`` / ``fid_te`` below the
    oracle's, cannot be earned (the oracle predicts the GT future: the ceiling of ``acc_own``, the floor of the
    FIDs): the classifier, its statistics or the protocol is suspect. The label-blind continuation's other-label
    Acc (``acc_other``) above chance (``100 / #actions``) means Acc rewards futures that ignore the label.
    Values are compared as printed (rounded to ``decimals[metric]``, 2 if absent); a missing value flags nothing.

    Args:
        where: the block's name (e.g. the dataset), the start of every line.
        methods: row label -> metric -> mean (``acc_own``, ``fid_tr``, ``fid_te``) of the methods' rows.
        oracle: the GT oracle row's means, or None.
        label_blind: the label-blind row's means (``acc_other``), or None.
        chance: ``100 / #actions``, or None.
        decimals: printed decimals per metric.

    Returns:
        The flag lines, methods in their order first.
    """
    def shown(vals: Mapping[str, float] | None, m: str) -> float | None:
        v = None if vals is None else vals.get(m)
        return None if v is None or v != v else round(float(v), int(decimals.get(m, 2)))

    out = []
    for name, vals in methods.items():
        for m, word, beyond in (("acc_own", "above", lambda a, o: a > o), ("fid_tr", "below", lambda a, o: a < o),
                                ("fid_te", "below", lambda a, o: a < o)):
            a, o = shown(vals, m), shown(oracle, m)
            if a is not None and o is not None and beyond(a, o):
                out.append(f"{where}: {name} has {m} {a} {word} the GT oracle's {o}: a prediction cannot beat the "
                           "GT future (check the classifier, its statistics, the protocol)")
    blind = shown(label_blind, "acc_other")
    if blind is not None and chance is not None and blind > round(chance, int(decimals.get("acc_other", 2))):
        out.append(f"{where}: the label-blind continuation has acc_other {blind} above chance ({chance:.1f} = "
                   "100 / #actions): Acc rewards futures that ignore the label")
    return out


FLAG_METRICS = ("acc_own", "acc_other", "fid_tr", "fid_te")
"""The metrics :func:`reference_flags` reads."""


def _table_flags(t: Table, specs: Mapping[str, Any], runs: pd.DataFrame, over: str, ddof: int) -> list[str]:
    """:func:`reference_flags` for every block of the outermost row axis of ``t`` (the whole table for one axis),
    on the runs of each row (its selector) aggregated as the cells are."""
    decimals = {m: int((specs.get("metrics") or {}).get(m, {}).get("decimals", 2)) for m in FLAG_METRICS}
    blocks: dict[str, list[int]] = {}
    for i, r in enumerate(t.rows):
        blocks.setdefault(r[0].md if len(r) > 1 else t.name, []).append(i)
    out = []
    for where, idx in blocks.items():
        methods: dict[str, dict[str, float]] = {}
        roles: dict[str, dict[str, float]] = {}
        chance = None
        for i in idx:
            group = select_runs(runs, t.select[i][0]) if t.select[i] else runs.iloc[0:0]
            vals = {}
            for m in FLAG_METRICS:
                st = aggregate(group, m, over, ddof) if not group.empty else None
                if st is not None:
                    vals[m] = st.mean
            if not t.reference[i]:
                methods[" ".join(e.md for e in t.rows[i][1:]) or t.rows[i][0].md] = vals
                continue
            role = str(t.rows[i][-1].role)
            roles[role] = vals
            if role == "label_blind" and not group.empty and "metrics.data_actions" in group:
                actions = group["metrics.data_actions"].dropna()
                chance = 100.0 / float(actions.iloc[0]) if len(actions) else None
        out += reference_flags(where, methods, roles.get("oracle"), roles.get("label_blind"), chance, decimals)
    return out


UNDEFINED = "n/a"
"""The cell of a metric its runs logged as NaN (undefined, e.g. ``len_corr`` of a constant predicted length)."""


def _undefined(group: pd.DataFrame, carrier: Entry) -> bool:
    """Whether a cell without a value is an undefined metric rather than a missing one: the carrier names a
    sibling metric (``undefined_with``) that the group's runs logged, so they logged this one too, as NaN."""
    col = f"metrics.{carrier.undefined_with}"
    return carrier.undefined_with is not None and not group.empty and col in group and bool(group[col].notna().any())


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
    refs = axis_entries(specs, t, "references", datasets) if t.get("references") and kind != "values" else []
    rows, is_ref = with_references(rows, refs)
    filt = t.get("filter") or {}
    out = Table(name, t, row_axes, col_axes, rows, cols, [], [], [], [], [], reference=is_ref,
                note=str(specs.get("reference_note", "")) if refs else "")
    missing: dict[tuple[tuple[str, str], ...], dict[str, str]] = {}
    n_tr: list[int] = []
    n_ev: list[int] = []
    for r, ref in zip(rows, is_ref, strict=True):
        crow, mrow, lrow, srow, metrow = [], [], [], [], []
        for c in cols:
            where = f"{name} cell ({', '.join(e.key for e in (*r, *c))})"
            sel, carrier = _merge({} if ref else filt, (*r, *c), where)  # a reference row: its own selector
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
            for e in r:  # a row that shows another metric in this column (the GT oracle's Acc: acc_own)
                metric = e.metric_as.get(metric, metric)
            stat = aggregate(group, metric, over, ddof) if not group.empty else None
            if group.empty:
                missing[tuple(sorted(sel.items()))] = sel
            else:
                n_tr.append(len(group))
                if stat is not None:
                    n_ev.append(len(seed_columns(group, metric)))
            dec = 2 if carrier.decimals is None else int(carrier.decimals)
            crow.append(stat)
            if stat is None and _undefined(group, carrier):
                mrow.append(UNDEFINED)
                lrow.append(UNDEFINED)
            else:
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
    out.flags = _table_flags(out, specs, runs, over, ddof) if refs and not runs.empty else []
    return out


def table_groups(tables: Sequence[Table], references: bool = True) -> list[dict[str, str]]:
    """The distinct (dataset, method, backbone, ablation) selectors of the tables' statistics cells, in order
    (without the reference rows' if not ``references``)."""
    groups: list[dict[str, str]] = []
    for t in tables:
        if t.spec.get("kind", "stats") == "values":
            continue
        for i, row in enumerate(t.select):
            if not references and t.reference[i]:
                continue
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
            if t.reference and t.reference[i]:  # a reference row never competes
                continue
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
