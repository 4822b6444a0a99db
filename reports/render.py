"""Writing a built :class:`~reports.tables.Table` as LaTeX (booktabs), Markdown and tidy CSV."""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

import pandas as pd

from reports.aggregate import describe_over
from reports.tables import Table


def axis_name(specs: Mapping[str, Any], axis: str) -> str:
    """Display name of an axis (``axis_names`` in the specs, else the axis key)."""
    return str((specs.get("axis_names") or {}).get(axis, axis))


def _plain(latex: str) -> str:
    """A caption's LaTeX as Markdown text: math de-dollared (``$FID_{tr}$`` -> ``FID_tr``), ± and × as symbols."""
    text = re.sub(r"\\textbf\{([^}]*)\}", r"\1", latex)
    text = re.sub(r"_\{([^}]*)\}", r"_\1", text)
    for a, b in ((r"\pm", "±"), (r"\times", "×"), (r"\uparrow", "↑"), (r"\downarrow", "↓"), ("$", ""), ("---", "—")):
        text = text.replace(a, b)
    return " ".join(text.split())


def caption(t: Table, over: str, latex: bool) -> str:
    """The spec's caption, what the ± is over, and a note on empty cells (Markdown: without the bold title)."""
    text = " ".join(str(t.spec.get("caption", t.spec.get("title", t.name))).split())
    if not latex:
        text = re.sub(r"^\\textbf\{[^}]*\}\s*", "", text)
    if t.spec.get("kind", "stats") != "values":
        text += " " + describe_over(over, t.n_train, t.n_eval)
    if t.missing:
        text += " --- marks a missing run."
    elif any(c is None for row in t.cells for c in row) and t.spec.get("kind", "stats") != "values":
        text += " --- marks a metric the runs did not compute."
    return text if latex else _plain(text)


def to_latex(t: Table, over: str, specs: Mapping[str, Any] | None = None) -> str:
    """A ``table`` environment: booktabs rules, row-axis labels in the first columns (their axis names
    in the last header row, from ``specs``), best cells bold."""
    index = pd.MultiIndex.from_tuples([tuple(e.latex for e in r) for r in t.rows]) if len(t.row_axes) > 1 \
        else pd.Index([r[0].latex for r in t.rows])
    columns = pd.MultiIndex.from_tuples([tuple(e.latex for e in c) for c in t.cols]) if len(t.col_axes) > 1 \
        else pd.Index([c[0].latex for c in t.cols])
    df = pd.DataFrame(t.text_latex, index=index, columns=columns)
    css = pd.DataFrame([["textbf:--rwrap;" if b else "" for b in row] for row in t.best], index=index,
                       columns=columns)
    styler = df.style.apply(lambda _: css, axis=None)
    styler = styler.hide(names=True, axis="index").hide(names=True, axis="columns")
    tex = styler.to_latex(hrules=True, column_format="l" * len(t.row_axes) + "c" * len(t.cols),
                          caption=caption(t, over, latex=True), label=t.spec.get("label"), position="t",
                          position_float="centering", multirow_align="naive", multicol_align="c",
                          clines="skip-last;data" if len(t.row_axes) > 1 else None)
    tex = _booktabs_rules(tex, len(t.row_axes) + len(t.cols))
    if specs is not None:  # "Dataset & Method & Acc ..." like the paper, instead of empty corner cells
        head, sep, body = tex.partition("\n\\midrule\n")
        lines = head.split("\n")
        cells = lines[-1].split(" & ")
        names = [axis_name(specs, a) for a in t.row_axes]
        if all(not c.strip() for c in cells[: len(names)]):
            lines[-1] = " & ".join([*names, *cells[len(names):]])
        tex = "\n".join(lines) + sep + body
    return tex


def _booktabs_rules(tex: str, n_cols: int) -> str:
    """Styler's block ``\\cline``s as booktabs rules: none before ``\\bottomrule``, full-width ones as
    ``\\midrule``, partial ones as ``\\cmidrule``."""
    tex = re.sub(r"(\\cline\{\d+-\d+\}\s*)+(?=\\bottomrule)", "", tex)
    tex = re.sub(r"(\\cline\{1-\d+\}\n)(\\cline\{\d+-\d+\}\n)*", r"\\midrule\n", tex)
    return re.sub(r"\\cline\{(\d+)-(\d+)\}", r"\\cmidrule(l){\1-\2}", tex)


def to_markdown(t: Table, specs: Mapping[str, Any], over: str) -> str:
    """A pipe table: row-axis columns (a repeated label left blank), then one column per column tuple."""
    head = [axis_name(specs, a) for a in t.row_axes] + [" ".join(e.md for e in c) for c in t.cols]
    lines = [f"**{t.spec.get('title', t.name)}.** {caption(t, over, latex=False)}", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    prev: tuple[str, ...] = ()
    for i, r in enumerate(t.rows):
        labels = [e.md for e in r]
        shown = [lab if prev[: k + 1] != tuple(labels[: k + 1]) else "" for k, lab in enumerate(labels)]
        prev = tuple(labels)
        cells = [f"**{x}**" if b else x for x, b in zip(t.text_md[i], t.best[i], strict=True)]
        lines.append("| " + " | ".join(shown + cells) + " |")
    return "\n".join(lines) + "\n"


def to_frame(t: Table, specs: Mapping[str, Any]) -> pd.DataFrame:
    """Tidy cells: one row per cell with its axis keys, selector, metric, mean, std, n, text, best."""
    recs = []
    for i, r in enumerate(t.rows):
        for j, c in enumerate(t.cols):
            st = t.cells[i][j]
            rec: dict[str, Any] = {"table": t.name}
            rec.update({axis_name(specs, a): e.md for a, e in zip(t.row_axes, r, strict=True)})
            rec.update({f"col_{a}": e.md for a, e in zip(t.col_axes, c, strict=True)})
            rec.update({k: t.select[i][j].get(k, "") for k in ("dataset", "method", "backbone", "ablation")})
            rec.update(metric=t.metric[i][j] or "", mean=None if st is None else st.mean,
                       std=None if st is None else st.std, n=0 if st is None else st.n, text=t.text_md[i][j],
                       best=t.best[i][j])
            recs.append(rec)
    return pd.DataFrame(recs)
